"""The ``realm`` command: one entry point, a subcommand per role."""

from __future__ import annotations

import argparse
import faulthandler
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType

from realm_swarm import __version__
from realm_swarm.config import Config, ConfigError, load_config
from realm_swarm.faults import FAULT_HELP, fault_overrides


def _bench(args: argparse.Namespace) -> int:
    if args.only in (None, "core"):
        from realm_swarm import bench

        bench.run()
        from realm_swarm import bench_estimator

        print()
        bench_estimator.run()
    if args.only in (None, "agent"):
        from agents import bench as agent_bench

        print()
        agent_bench.run()
    if args.only in (None, "team"):
        from agents import bench_team

        print()
        bench_team.run()
    if args.only in (None, "sim"):
        from sim_server import bench as sim_bench

        print()
        sim_bench.run()
    if args.only in (None, "explore"):
        from agents import bench_explore

        print()
        bench_explore.run()
    return 0


def add_run_outputs(parser: argparse.ArgumentParser) -> None:
    """What a supervised run writes and prints (``launch`` and ``demo``)."""
    parser.add_argument("--no-record", action="store_true", help="do not write recording.rrd")
    parser.add_argument("--no-plots", action="store_true", help="do not write the PNG plots at the end")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    parser.add_argument("--progress-every", type=float, default=10.0, metavar="S",
                        help="seconds between progress lines when not on a terminal")


def add_common(parser: argparse.ArgumentParser) -> None:
    """Config overrides and the Zenoh arguments every networked role shares."""
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a config value (TOML syntax; repeatable)")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on (repeatable)")
    parser.add_argument("--mode", choices=("peer", "client", "router"), help="Zenoh session mode")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC", help=FAULT_HELP)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def all_overrides(args: argparse.Namespace) -> list[str]:
    """``--set`` items followed by those ``--fault`` specs stand for (ConfigError on a bad spec)."""
    try:
        return list(args.overrides) + fault_overrides(list(getattr(args, "fault", [])))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def resolve_config(args: argparse.Namespace, extra: list[str] | None = None) -> Config:
    """Load ``args.config`` with ``--set`` and the Zenoh arguments applied."""
    overrides = list(extra or []) + all_overrides(args)
    if args.connect is not None:
        overrides.append(f"zenoh.connect={json.dumps(args.connect)}")
    if args.listen is not None:
        overrides.append(f"zenoh.listen={json.dumps(args.listen)}")
    if args.mode:
        overrides.append(f'zenoh.mode="{args.mode}"')
    return load_config(args.config, overrides)


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()

    def handler(signum: int, _frame: FrameType | None) -> None:
        logging.getLogger("realm").info("signal %d: stopping", signum)
        # If shutdown hangs (e.g. inside a Zenoh close), leave the threads' stacks in the log.
        faulthandler.dump_traceback_later(4.0, exit=False)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def _sim(args: argparse.Namespace) -> int:
    from sim_server import runner

    extra = []
    if args.map:
        extra.append(f"world.map={json.dumps(str(Path(args.map).resolve()))}")
    if args.lockstep:
        extra.append("run.lockstep=true")
    if args.duration is not None:
        extra.append(f"run.duration_s={args.duration}")
    cfg = resolve_config(args, extra)
    base = Path(args.config).resolve().parent if args.config else None
    code = runner.main(cfg, Path(args.out) if args.out else None, base, _stop_on_signals(), args.mavlink)
    if args.out:
        summary = json.loads((Path(args.out) / "summary.json").read_text())
        print(format_summary(summary))
    return code


def _agent(args: argparse.Namespace) -> int:
    from agents import runner
    from agents.mavlink_vehicle import parse_vehicle

    cfg = resolve_config(args)
    try:
        url = parse_vehicle(args.vehicle)
    except ValueError as exc:
        print(f"realm agent: {exc}", file=sys.stderr)
        return 2
    if not 0 <= args.id < cfg.robots.count:
        print(f"realm agent: --id {args.id} outside the team 0..{cfg.robots.count - 1}", file=sys.stderr)
        return 2
    return runner.main(cfg, args.id, _stop_on_signals(), url)


def _goal(args: argparse.Namespace) -> int:
    from realm_swarm import keys
    from realm_swarm.robot_messages import Goal
    from realm_swarm.transport import Bus, zenoh_config

    cfg = resolve_config(args)
    swarm = args.swarm or cfg.run.swarm
    try:
        # The wall clock in ns as the sequence number: later goals from any operator host with a
        # sane clock are newer, and a replay of this one is refused by the robot.
        goal = Goal(float(args.x), float(args.y), float(args.hold), time.time_ns())
        payload = Goal.parse(goal.to_bytes()).to_bytes()  # same validation the agent applies
    except ValueError as exc:
        print(f"realm goal: {exc}", file=sys.stderr)
        return 2
    bus = Bus(zenoh_config(cfg.zenoh, role="operator"))
    answers: list[str] = []
    try:
        # A fresh peer needs a moment to learn routes to the robot: ask again until answered.
        deadline = time.monotonic() + args.timeout
        while not answers and time.monotonic() < deadline:
            wait = min(1.0, max(deadline - time.monotonic(), 0.1))
            for reply in bus.session.get(keys.robot(swarm, args.robot, "goal"), payload=payload, timeout=wait):
                if reply.ok is not None:
                    answers.append(reply.ok.payload.to_bytes().decode(errors="replace"))
                elif reply.err is not None:
                    answers.append(f"error: {reply.err.payload.to_bytes().decode(errors='replace')}")
    finally:
        bus.close()
    if not answers:
        print(f"realm goal: robot {args.robot} of swarm {swarm!r} did not answer within {args.timeout:.1f}s",
              file=sys.stderr)
        return 1
    for answer in answers:
        print(f"robot {args.robot}: {answer}")
    return 0 if all(a.startswith("accepted") for a in answers) else 1


def _launch(args: argparse.Namespace) -> int:
    from realm_swarm import launch

    cfg = resolve_config(args)
    out = Path(args.out) if args.out else Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    from realm_swarm.progress import Progress

    code = launch.main(cfg, args.config, all_overrides(args), out, args.lockstep, _stop_on_signals(),
                       record=not args.no_record, plots=not args.no_plots,
                       progress=None if args.quiet else Progress("run", sys.stderr, args.progress_every),
                       mavlink_port=args.mavlink)
    summary = out / "summary.json"
    if summary.exists():
        print(format_summary(json.loads(summary.read_text())))
        print(f"run directory: {out}")
        if (out / "recording.rrd").exists():
            print(f"recording: {out / 'recording.rrd'}  (open with: rerun {out / 'recording.rrd'})")
        if (out / "plots").is_dir():
            print(f"plots: {out / 'plots'}")
    return code


DEMOS = {"explore": "demo_explore.toml", "corners": "demo.toml"}
"""``realm demo NAME``: the scenario file in the project's ``configs/``."""


def _demo(args: argparse.Namespace) -> int:
    configs = Path(__file__).resolve().parents[1] / "configs"
    path = configs / DEMOS[args.name]
    if not path.is_file():
        print(f"realm demo: {path} not found (the demos need the project's configs/ folder: run from a "
              "source checkout, or `realm launch CONFIG --lockstep` with a scenario file)", file=sys.stderr)
        return 2
    args.config = str(path)
    args.lockstep = True
    args.out = args.out or str(Path("runs") / ("demo" if args.name == "explore" else f"demo-{args.name}"))
    return _launch(args)


def _eval(args: argparse.Namespace) -> int:
    from realm_swarm import evaluate

    out = Path(args.out) if args.out else Path("runs") / ("eval-" + time.strftime("%Y%m%d-%H%M%S"))
    try:
        seeds = [int(x) for x in args.seeds.split(",")] if args.seeds else None
        table = evaluate.run_suite(Path(args.suite), out, args.variant, seeds, scenarios=args.scenario)
    except evaluate.SuiteError as exc:
        print(f"realm eval: {exc}", file=sys.stderr)
        return 2
    print((out / "table.md").read_text() if table else "(no runs)")
    print(f"table: {out / 'table.md'} and {out / 'table.csv'}")
    return 0


def _swarm_config(args: argparse.Namespace) -> Config:
    extra = [f"run.swarm={json.dumps(args.swarm)}"] if args.swarm else []
    return resolve_config(args, extra)


def _viz(args: argparse.Namespace) -> int:
    from realm_swarm.viz import subscriber

    cfg = _swarm_config(args)
    if args.spawn:
        sink = subscriber.Sink("spawn")
    elif args.connect_viewer:
        sink = subscriber.Sink("connect", args.connect_viewer)
    else:
        sink = subscriber.Sink("save", args.save or f"{cfg.run.swarm}.rrd")
    base = Path(args.config).resolve().parent if args.config else None
    return subscriber.main(cfg, sink, _stop_on_signals(), base, args.duration, draw_world=not args.no_world)


def _status(args: argparse.Namespace) -> int:
    from realm_swarm import status

    cfg = _swarm_config(args)
    expected = cfg.robots.count if args.config else 0
    return status.main(cfg, _stop_on_signals(), args.once, args.wait, args.interval, expected)


def _plot(args: argparse.Namespace) -> int:
    from realm_swarm.plots import render

    try:
        if args.picture:
            paths = [render.render_picture(Path(args.run_dir), Path(args.picture))]
        else:
            paths = render.render_run(Path(args.run_dir), Path(args.out) if args.out else None)
    except (OSError, ValueError) as exc:
        print(f"realm plot: {exc}", file=sys.stderr)
        return 1
    for path in paths:
        print(path)
    return 0


def _certs(args: argparse.Namespace) -> int:
    from realm_swarm import certs

    try:
        sans = tuple(args.san or ["IP:127.0.0.1"])
        made = certs.make(Path(args.dir), args.robots, tuple(args.guest), sans, args.days)
    except certs.CertError as exc:
        print(f"realm certs: {exc}", file=sys.stderr)
        return 1
    for identity in made:
        print(f"{identity.name:<12} CN={identity.common_name}")
    print(f"credentials in {args.dir} (private keys and passwords: keep them out of version control)")
    return 0


def format_summary(summary: dict[str, object]) -> str:
    """The summary as a two-column table."""
    width = max(len(k) for k in summary)
    rows = []
    for key, value in summary.items():
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        rows.append(f"{key:<{width}}  {text}")
    return "\n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    """Argument parser for every subcommand."""
    parser = argparse.ArgumentParser(prog="realm", description="Line-of-sight keeping multi-robot runtime.")
    parser.add_argument("--version", action="version", version=f"realm-swarm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="time the math core and the simulator against baselines; print a table")
    bench.add_argument("--only", choices=("core", "agent", "team", "sim", "explore"),
                       help="run one part only (explore: the long exploration rows, ~30 min here)")
    bench.set_defaults(func=_bench)
    sim = sub.add_parser("sim", help="run the simulator process (world, lidar, physics, truth) over Zenoh")
    sim.add_argument("config", nargs="?", help="scenario TOML (defaults apply when omitted)")
    sim.add_argument("--map", help="ROS map_server yaml to use as the world")
    sim.add_argument("--lockstep", action="store_true", help="advance only when every live robot answered")
    sim.add_argument("--duration", type=float, help="sim time to run [s] (0 = until stopped)")
    sim.add_argument("--out", help="run directory to write (metrics.jsonl, summary.json, logs/)")
    sim.add_argument("--mavlink", type=int, metavar="BASE_PORT",
                     help="also expose robot i as a simulated MAVLink vehicle on UDP 127.0.0.1:BASE_PORT+i "
                          "(system id i+1; mavlink.sim_autopilot picks ArduPilot or PX4 semantics)")
    add_common(sim)
    sim.set_defaults(func=_sim)
    agent = sub.add_parser("agent", help="run one robot: visible region, estimator and controller over Zenoh")
    agent.add_argument("config", nargs="?", help="scenario TOML (defaults apply when omitted)")
    agent.add_argument("--id", type=int, required=True, help="robot id, 0..robots.count-1")
    agent.add_argument("--vehicle", default="sim",
                       help="'sim' (the simulator process) or 'mavlink:<pymavlink connection>', e.g. "
                            "mavlink:udpout:127.0.0.1:14560 (a simulated vehicle), mavlink:udpin:0.0.0.0:14550, "
                            "mavlink:tcp:127.0.0.1:5760, mavlink:/dev/ttyACM0,921600")
    add_common(agent)
    agent.set_defaults(func=_agent)
    launch = sub.add_parser("launch", help="start the sim and one process per robot; write a run directory")
    launch.add_argument("config", nargs="?", help="scenario TOML (defaults apply when omitted)")
    launch.add_argument("--lockstep", action="store_true", help="reproducible, faster than real time")
    launch.add_argument("--out", help="run directory (default runs/<timestamp>)")
    add_run_outputs(launch)
    launch.add_argument("--mavlink", type=int, metavar="BASE_PORT",
                        help="robots are simulated MAVLink vehicles on UDP 127.0.0.1:BASE_PORT+i, flown by the "
                             "agents through --vehicle mavlink:...")
    add_common(launch)
    launch.set_defaults(func=_launch)
    demo = sub.add_parser("demo", help="run a built-in demo headless in lockstep: 'explore' (default; the office "
                                       "explored by 4 robots) or 'corners' (robot 0 round 5 goals)")
    demo.add_argument("name", nargs="?", default="explore", choices=sorted(DEMOS))
    demo.add_argument("--out", help="run directory (default runs/demo, runs/demo-corners)")
    add_run_outputs(demo)
    demo.set_defaults(func=_demo, mavlink=None)
    add_common(demo)
    ev = sub.add_parser("eval", help="run scenarios x controller variants x seeds headless; write a table")
    ev.add_argument("suite", help="suite TOML (see configs/eval/)")
    ev.add_argument("--out", help="output directory (default runs/eval-<timestamp>)")
    ev.add_argument("--variant", help="run only these variants, comma-separated (plus the 'alone' baseline)")
    ev.add_argument("--seeds", help="comma-separated seeds instead of the suite's")
    ev.add_argument("--scenario", help="run only these scenarios, comma-separated")
    ev.set_defaults(func=_eval)
    goal = sub.add_parser("goal", help="send a goal to one robot and print its answer")
    goal.add_argument("robot", type=int)
    goal.add_argument("x", type=float, help="[m; world]")
    goal.add_argument("y", type=float, help="[m; world]")
    goal.add_argument("--hold", type=float, default=0.0, help="seconds to hold once reached")
    goal.add_argument("--swarm", help="swarm name (default: run.swarm of the config)")
    goal.add_argument("--config", dest="config", help="scenario TOML for the Zenoh settings")
    goal.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the answer")
    add_common(goal)
    goal.set_defaults(func=_goal)
    viz = sub.add_parser("viz", help="record a running swarm (over Zenoh) to rerun: an .rrd file or a viewer")
    viz.add_argument("config", nargs="?", help="scenario TOML: swarm name, Zenoh settings and the world to draw")
    viz.add_argument("--swarm", help="swarm name (default: run.swarm of the config)")
    where = viz.add_mutually_exclusive_group()
    where.add_argument("--save", metavar="FILE", help="write an .rrd file (default <swarm>.rrd)")
    where.add_argument("--spawn", action="store_true", help="spawn a rerun viewer and stream to it")
    where.add_argument("--connect-viewer", metavar="URL",
                       help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    viz.add_argument("--duration", type=float, help="stop after this many seconds of wall time")
    viz.add_argument("--no-world", action="store_true", help="do not draw the config's world")
    add_common(viz)
    viz.set_defaults(func=_viz)
    status = sub.add_parser("status", help="live table of the robots of a swarm found over Zenoh")
    status.add_argument("config", nargs="?", help="scenario TOML (its robots.count lists robots never seen)")
    status.add_argument("--swarm", help="swarm name (default: run.swarm of the config)")
    status.add_argument("--once", action="store_true", help="print one table and exit")
    status.add_argument("--wait", type=float, default=3.0, help="--once: longest wait for the robots [s]")
    status.add_argument("--interval", type=float, default=1.0, help="redraw period [s]")
    add_common(status)
    status.set_defaults(func=_status)
    plot = sub.add_parser("plot", help="render the PNG plots of a run directory (metrics.jsonl, summary.json)")
    plot.add_argument("run_dir")
    plot.add_argument("--out", help="directory for the PNGs (default RUN_DIR/plots)")
    plot.add_argument("--picture", metavar="FILE", help="write only the map figure, to FILE (the README picture)")
    plot.set_defaults(func=_plot)
    certs = sub.add_parser("certs", help="make test credentials for configs/zenoh/secure.json5 (CA, certificates, "
                                         "keys, passwords) with openssl")
    certs.add_argument("dir", help="empty directory to write (e.g. runs/secure; never commit it)")
    certs.add_argument("--robots", type=int, default=4, help="robot identities robot-0.. to make")
    certs.add_argument("--guest", action="append", default=[], metavar="NAME",
                       help="also an authenticated non-member identity NAME (CN realm-guest; for tests)")
    certs.add_argument("--san", action="append", default=None, metavar="IP:ADDR|DNS:NAME",
                       help="subjectAltName of every certificate: the addresses peers dial (default IP:127.0.0.1)")
    certs.add_argument("--days", type=int, default=30, help="validity [days]")
    certs.set_defaults(func=_certs)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; returns the exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if getattr(args, "verbose", False) else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        code: int = args.func(args)
    except ConfigError as exc:
        print(f"realm: config error: {exc}", file=sys.stderr)
        return 2
    return code


if __name__ == "__main__":
    sys.exit(main())
