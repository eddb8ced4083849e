"""Process helpers for integration tests: free ports, spawning, waiting, teardown."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_args(port: int, *, listen: bool) -> list[str]:
    """Zenoh arguments that keep all traffic on loopback: listen on or connect to 127.0.0.1:port."""
    args = ["--set", "zenoh.multicast_scouting=false"]
    if listen:
        return [*args, "--listen", f"tcp/127.0.0.1:{port}"]
    return [*args, "--listen", "tcp/127.0.0.1:0", "--connect", f"tcp/127.0.0.1:{port}"]


def spawn(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    """Start ``python args...`` from the repo root with output to ``log``."""
    out = log.open("wb")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=env)


def stop(proc: subprocess.Popen[bytes], grace_s: float = 5.0) -> int:
    """SIGINT, then SIGKILL after ``grace_s``; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=grace_s)
    return int(proc.returncode)


@contextlib.contextmanager
def running(*procs: subprocess.Popen[bytes]) -> Iterator[None]:
    """Tear every process down on exit, however the block ends."""
    try:
        yield
    finally:
        for p in procs:
            stop(p)


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``condition`` until true or raise naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f}s waiting for {what}")
        time.sleep(0.05)
