"""``realm launch``: the sim and one process per robot, supervised, into one run directory."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO

from realm_swarm.config import Config

log = logging.getLogger("realm.launch")

GRACE_S = 5.0
"""Wall time a process gets to stop after SIGINT before SIGKILL."""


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


def _stop(proc: subprocess.Popen[bytes], name: str) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=GRACE_S)
    except subprocess.TimeoutExpired:
        log.warning("%s ignored SIGINT for %.0fs; killing it", name, GRACE_S)
        proc.kill()
        proc.wait(timeout=GRACE_S)


def main(
    cfg: Config,
    config_path: str | None,
    overrides: list[str],
    out: Path,
    lockstep: bool,
    stop: threading.Event,
    mavlink_port: int | None = None,
) -> int:
    """Run the scenario; returns the sim's exit code (non-zero when the run failed).

    ``mavlink_port``: the sim exposes robot i as a MAVLink vehicle on UDP 127.0.0.1:port+i and
    every robot process flies it (``--vehicle mavlink:udpout:127.0.0.1:port+i``).
    """
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    port = free_loopback_port()
    base = [sys.executable, "-m", "realm_swarm.cli"]
    cfg_arg = [config_path] if config_path else []
    sets: list[str] = []
    for item in overrides:
        sets += ["--set", item]
    # Everything stays on loopback unless the config names its own endpoints.
    net = ["--set", "zenoh.multicast_scouting=false"] if not cfg.zenoh.connect and not cfg.zenoh.listen else []
    sim_net = [*net, "--listen", f"tcp/127.0.0.1:{port}"] if net else []
    if not net:
        agent_net: list[str] = []
    elif cfg.zenoh.launch_topology == "star":
        agent_net = [*net, "--set", 'zenoh.mode="client"', "--connect", f"tcp/127.0.0.1:{port}"]
    else:
        agent_net = [*net, "--listen", "tcp/127.0.0.1:0", "--connect", f"tcp/127.0.0.1:{port}"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    files: list[IO[bytes]] = []

    def spawn(name: str, args: list[str]) -> subprocess.Popen[bytes]:
        f = (logs / f"{name}.out").open("wb")
        files.append(f)
        return subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, env=env)

    mode = ["--lockstep"] if lockstep else []
    agent_mode = ["--set", "run.lockstep=true"] if lockstep else []
    wait = ["--set", "run.wait_for_team=true"]
    fleet = ["--mavlink", str(mavlink_port)] if mavlink_port is not None else []

    def vehicle(i: int) -> list[str]:
        return [] if mavlink_port is None else ["--vehicle", f"mavlink:udpout:127.0.0.1:{mavlink_port + i}"]

    sim = spawn("sim", [*base, "sim", *cfg_arg, *sets, *mode, *wait, *fleet, "--out", str(out), *sim_net])
    agents = {
        i: spawn(f"agent{i}", [*base, "agent", *cfg_arg, *sets, "--id", str(i), *agent_mode, *vehicle(i), *agent_net])
        for i in range(cfg.robots.count)
    }
    log.info("launched sim (pid %d) and %d robots; run directory %s", sim.pid, len(agents), out)
    started = time.monotonic()
    reported: set[int] = set()
    try:
        while sim.poll() is None:
            if stop.wait(0.2):
                log.info("stopping on request")
                _stop(sim, "sim")
                break
            for i, proc in agents.items():
                if proc.poll() is not None and i not in reported:
                    reported.add(i)
                    log.warning("robot %d exited with code %s (see logs/agent%d.out)", i, proc.returncode, i)
    finally:
        elapsed = time.monotonic() - started
        cpu = {i: cpu_seconds(p.pid) for i, p in agents.items()}
        _stop(sim, "sim")
        for i, proc in agents.items():
            _stop(proc, f"robot {i}")
        for f in files:
            f.close()
    summary_path = out / "summary.json"
    if not summary_path.exists():
        log.error("the sim wrote no summary (exit code %s); see %s", sim.returncode, logs / "sim.out")
        return 1
    summary = json.loads(summary_path.read_text())
    summary["robot_exit_codes"] = {str(i): p.returncode for i, p in agents.items()}
    summary["wall_time_s"] = round(elapsed, 3)
    known = [c for c in cpu.values() if c is not None]
    summary["robot_cpu_fraction_mean"] = round(sum(known) / len(known) / elapsed, 4) if known and elapsed else None
    summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    if summary.get("status") != "completed":
        log.error("run %s: %s", summary.get("status"), summary.get("error"))
        return sim.returncode or 1
    return 0

