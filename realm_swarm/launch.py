"""``realm launch``: the sim and one process per robot, supervised, into one run directory."""

from __future__ import annotations

import json
import logging
import os
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from realm_swarm.config import Config, ConfigError
from realm_swarm.fault_schedule import SignalSchedule
from realm_swarm.progress import MetricsTail, Progress, snapshot_from_record

log = logging.getLogger("realm.launch")

GRACE_S = 5.0
"""Wall time a process gets to stop after SIGINT before SIGKILL."""
WARM_UP_TIMEOUT_S = 600.0
"""How long the one-process kernel compile may take before the robots start anyway."""
RECORDER_NICENESS = 10
RECORDER_GRACE_S = 60.0
"""The recorder works off its queue after SIGINT (up to 30 s) before it closes the file."""
RECORDER_READY_S = 30.0
"""Wall time the recorder gets to subscribe before the run starts without it."""


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time [s] of a live process (Linux /proc), None if unavailable."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class _CpuSample:
    """CPU seconds of the sim and of each robot process at one instant."""

    at: float
    sim_s: float | None
    robots_s: dict[int, float | None]

    @classmethod
    def take(cls, sim_pid: int, robot_pids: dict[int, int]) -> _CpuSample:
        return cls(time.monotonic(), cpu_seconds(sim_pid), {i: cpu_seconds(p) for i, p in robot_pids.items()})

    def fractions(self, end: _CpuSample) -> tuple[float | None, float | None]:
        """(mean CPU fraction of a robot process, of the sim) between this sample and ``end``."""
        span = end.at - self.at
        if span <= 0.0:
            return None, None
        used = [e - b for i, b in self.robots_s.items() if b is not None and (e := end.robots_s.get(i)) is not None]
        robots = round(sum(used) / len(used) / span, 4) if used else None
        sim = round((end.sim_s - self.sim_s) / span, 4) if end.sim_s is not None and self.sim_s is not None else None
        return robots, sim


def _stop(proc: subprocess.Popen[bytes], name: str, grace_s: float = GRACE_S) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        log.warning("%s ignored SIGINT for %.0fs; killing it", name, grace_s)
        proc.kill()
        proc.wait(timeout=GRACE_S)


def _children_cpu_s() -> float:
    """User + system CPU [s] of this process's reaped children so far."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _wait_ready(proc: subprocess.Popen[bytes], log_path: Path, marker: str, stop: threading.Event) -> bool:
    """Until ``marker`` shows in ``log_path`` (True), or the process ends, ``stop`` or the deadline (False)."""
    deadline = time.monotonic() + RECORDER_READY_S
    while time.monotonic() < deadline and proc.poll() is None:
        if marker in log_path.read_text(errors="replace"):
            return True
        if stop.wait(0.05):
            return False
    return False


def _warm_up(log_path: Path, env: dict[str, str], stop: threading.Event) -> None:
    """Compile the robots' numba kernels in one process before the robots start (``agents.warm``).

    With a cold cache every robot compiled them at once: 16 robots on 2 cores were not alive
    within ``run.start_timeout_s``. With a warm cache this takes about a second (the imports).
    """
    started = time.monotonic()
    with log_path.open("wb") as f:
        proc = subprocess.Popen([sys.executable, "-m", "agents.warm", "--map"], stdout=f, stderr=subprocess.STDOUT,
                                env=env)
        while proc.poll() is None and time.monotonic() - started < WARM_UP_TIMEOUT_S:
            if stop.wait(0.1):
                break
        if proc.poll() is None:
            _stop(proc, "kernel warm-up")
    took = time.monotonic() - started
    if proc.returncode != 0:
        log.warning("compiling the robots' kernels beforehand failed (exit %s after %.1f s, see %s); "
                    "each robot compiles its own", proc.returncode, took, log_path)
    elif took > 5.0:
        log.info("compiled the robots' numba kernels in %.1f s (a fresh checkout has no compile cache)", took)


def main(
    cfg: Config,
    config_path: str | None,
    overrides: list[str],
    out: Path,
    lockstep: bool,
    stop: threading.Event,
    record: bool = True,
    plots: bool = True,
    progress: Progress | None = None,
    mavlink_port: int | None = None,
) -> int:
    """Run the scenario; returns the sim's exit code (non-zero when the run failed).

    ``record``: a separate ``realm viz`` process writes ``recording.rrd`` (it subscribes
    before the sim starts; the sim connects to it, so no tick is missed). ``plots``: the
    PNGs of ``realm plot`` are written to ``out/plots`` at the end.
    ``mavlink_port``: the sim exposes robot i as a MAVLink vehicle on UDP 127.0.0.1:port+i and
    every robot process flies it (``--vehicle mavlink:udpout:127.0.0.1:port+i``).
    """
    if cfg.zenoh.secure_dir and cfg.zenoh.launch_topology == "star":
        # Access control is per link: robots refuse goals that the sim relays (it is a member).
        raise ConfigError('zenoh.secure_dir needs zenoh.launch_topology = "mesh": access control is per link, '
                          "and robots refuse goals the sim relays (see docs/security.md)")
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    port = free_loopback_port()
    scheme = "tls" if cfg.zenoh.secure_dir else "tcp"
    base = [sys.executable, "-m", "realm_swarm.cli"]
    cfg_arg = [config_path] if config_path else []
    sets: list[str] = []
    for item in overrides:
        sets += ["--set", item]
    # Everything stays on loopback unless the config names its own endpoints.
    net = ["--set", "zenoh.multicast_scouting=false"] if not cfg.zenoh.connect and not cfg.zenoh.listen else []
    sim_net = [*net, "--listen", f"{scheme}/127.0.0.1:{port}"] if net else []
    if not net:
        agent_net: list[str] = []
    elif cfg.zenoh.launch_topology == "star":
        agent_net = [*net, "--set", 'zenoh.mode="client"', "--connect", f"{scheme}/127.0.0.1:{port}"]
    else:
        agent_net = [*net, "--listen", f"{scheme}/127.0.0.1:0", "--connect", f"{scheme}/127.0.0.1:{port}"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    files: list[IO[bytes]] = []

    def spawn(name: str, args: list[str], niceness: int = 0) -> subprocess.Popen[bytes]:
        f = (logs / f"{name}.out").open("wb")
        files.append(f)
        renice = (lambda: os.nice(niceness)) if niceness else None
        return subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, env=env, preexec_fn=renice)

    recorder: subprocess.Popen[bytes] | None = None
    if record:
        from realm_swarm.viz.subscriber import READY

        rec_port = free_loopback_port()
        rec_net = [*net, "--listen", f"{scheme}/127.0.0.1:{rec_port}"] if net else []
        # Niced: on a busy machine the robots get the CPU first; the recorder catches up from its queue.
        recorder = spawn("recorder", [*base, "viz", *cfg_arg, *sets, "--save", str(out / "recording.rrd"), *rec_net],
                         niceness=RECORDER_NICENESS)
        if _wait_ready(recorder, logs / "recorder.out", READY, stop):
            sim_net = [*sim_net, "--connect", f"{scheme}/127.0.0.1:{rec_port}"] if net else sim_net
        else:
            log.warning("the recorder did not come up (see logs/recorder.out); running without recording.rrd")
            _stop(recorder, "recorder")
            recorder = None
    mode = ["--lockstep"] if lockstep else []
    agent_mode = ["--set", "run.lockstep=true"] if lockstep else []
    wait = ["--set", "run.wait_for_team=true"]
    fleet = ["--mavlink", str(mavlink_port)] if mavlink_port is not None else []

    def vehicle(i: int) -> list[str]:
        return [] if mavlink_port is None else ["--vehicle", f"mavlink:udpout:127.0.0.1:{mavlink_port + i}"]

    _warm_up(logs / "warm-up.out", env, stop)
    sim = spawn("sim", [*base, "sim", *cfg_arg, *sets, *mode, *wait, *fleet, "--out", str(out), *sim_net])
    agents = {
        i: spawn(f"agent{i}", [*base, "agent", *cfg_arg, *sets, "--id", str(i), *agent_mode, *vehicle(i), *agent_net],
                 cfg.run.robot_niceness)
        for i in range(cfg.robots.count)
    }
    log.info("launched sim (pid %d) and %d robots; run directory %s", sim.pid, len(agents), out)
    started = time.monotonic()
    reported: set[int] = set()
    tail = MetricsTail(out / "metrics.jsonl")
    duration = cfg.run.duration_s if cfg.run.duration_s > 0 else None
    goals_total = len(cfg.agent.goals) or None
    rec_cpu: float | None = None
    faults = SignalSchedule.from_config(cfg.faults)
    sim_t: float | None = None
    running: _CpuSample | None = None
    latest: _CpuSample | None = None
    try:
        while sim.poll() is None:
            # Scheduled faults go by sim time, read from metrics.jsonl: look often while some are due.
            if stop.wait(0.02 if faults.pending else 0.2):
                log.info("stopping on request")
                _stop(sim, "sim")
                break
            for i, proc in agents.items():
                if proc.poll() is not None and i not in reported:
                    reported.add(i)
                    log.warning("robot %d exited with code %s (see logs/agent%d.out)", i, proc.returncode, i)
            if (rec := tail.last()) is not None:
                sim_t = float(rec.get("t", 0.0))
                # Sampled while the sim lives: once it has exited and been reaped its /proc entry is gone.
                latest = _CpuSample.take(sim.pid, {i: p.pid for i, p in agents.items()})
                running = running or latest
                if progress is not None:
                    progress.update(snapshot_from_record(rec, duration, goals_total))
            for due in faults.due(sim_t):
                proc = agents[due.robot]
                delivered = proc.poll() is None
                if delivered:
                    proc.send_signal(due.signum)
                log.warning("fault: %s robot %d at t=%.2fs (scheduled %.2fs)%s", due.action, due.robot,
                            sim_t or 0.0, due.at_s, "" if delivered else ": its process had already exited")
                faults.sent(due, sim_t or 0.0, time.monotonic() - started, delivered)
    finally:
        elapsed = time.monotonic() - started
        for i in sorted(faults.stopped):  # a stopped process cannot act on SIGINT
            if agents[i].poll() is None:
                agents[i].send_signal(signal.SIGCONT)
        cpu = {i: cpu_seconds(p.pid) for i, p in agents.items()}
        _stop(sim, "sim")
        for i, proc in agents.items():
            _stop(proc, f"robot {i}")
        if recorder is not None:
            # Everything else is reaped by now: the children's CPU grows by the recorder's alone,
            # including the queue it still works off after SIGINT.
            before = _children_cpu_s()
            _stop(recorder, "recorder", RECORDER_GRACE_S)
            rec_cpu = _children_cpu_s() - before
        if progress is not None:
            if (rec := tail.last()) is not None:
                progress.update(snapshot_from_record(rec, duration, goals_total))
            progress.close()
        for f in files:
            f.close()
    summary_path = out / "summary.json"
    if not summary_path.exists():
        log.error("the sim wrote no summary (exit code %s); see %s", sim.returncode, logs / "sim.out")
        return 1
    summary = json.loads(summary_path.read_text())
    summary["robot_exit_codes"] = {str(i): p.returncode for i, p in agents.items()}
    summary["faults"] = {
        "signals": faults.events,
        "signals_not_sent": [{"robot": d.robot, "action": d.action, "at_s": d.at_s} for d in faults.pending],
        "partitions": [{"groups": p.groups, "from_s": p.from_s, "until_s": p.until_s} for p in cfg.faults.partition],
        "radio": {"loss": cfg.radio.loss, "delay_s": cfg.radio.delay_s, "jitter_s": cfg.radio.jitter_s},
    }
    summary["wall_time_s"] = round(elapsed, 3)
    known = [c for c in cpu.values() if c is not None]
    summary["robot_cpu_fraction_mean"] = round(sum(known) / len(known) / elapsed, 4) if known and elapsed else None
    # The same from the sim's first tick record on: start-up (imports, kernel loads, joining) left out.
    robots_run, sim_run = running.fractions(latest) if running is not None and latest is not None else (None, None)
    summary["robot_cpu_fraction_running_mean"] = robots_run
    summary["sim_cpu_fraction_running"] = sim_run
    # The recorder's CPU [s] (its start-up and its catch-up after SIGINT included) per wall second of the run.
    summary["recorder_cpu_fraction"] = round(rec_cpu / elapsed, 4) if rec_cpu is not None and elapsed else None
    summary["recording"] = "recording.rrd" if recorder is not None and (out / "recording.rrd").exists() else None
    summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    if plots:
        try:
            from realm_swarm.plots.render import render_run

            render_run(out)
        except (OSError, ValueError) as exc:
            log.warning("plots not written: %s", exc)
    if summary.get("status") != "completed":
        log.error("run %s: %s", summary.get("status"), summary.get("error"))
        return sim.returncode or 1
    return 0

