"""Helpers for tests of the secured deployment: credentials, process arguments, in-test Zenoh clients."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from realm_swarm.config import ZenohConfig
from realm_swarm.transport import Bus, Inbound, zenoh_config
from tests.integration.procs import ROOT

SECURE_JSON5 = ROOT / "configs" / "zenoh" / "secure.json5"


def make_credentials(out: Path, robots: int, *guests: str) -> Path:
    """``realm certs out --robots N [--guest G ...]`` (the documented way), into a test directory."""
    args = [sys.executable, "-m", "realm_swarm.cli", "certs", str(out), "--robots", str(robots)]
    for g in guests:
        args += ["--guest", g]
    done = subprocess.run(args, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    return out


def secure_sets(creds: Path, identity: str = "") -> list[str]:
    """``--set`` arguments that put a process on the secured mesh with ``creds``."""
    sets = ["--set", f'zenoh.config_file="{SECURE_JSON5}"', "--set", f'zenoh.secure_dir="{creds}"',
            "--set", "zenoh.multicast_scouting=false"]
    return [*sets, "--set", f'zenoh.identity="{identity}"'] if identity else sets


def tls_args(port: int, *, listen: bool) -> list[str]:
    """Listen on, or connect to, tls/127.0.0.1:port (and listen on a free port, so gossip can mesh)."""
    if listen:
        return ["--listen", f"tls/127.0.0.1:{port}"]
    return ["--listen", "tls/127.0.0.1:0", "--connect", f"tls/127.0.0.1:{port}"]


def client(port: int, creds: Path | None, identity: str, scheme: str = "tls") -> Bus:
    """An in-test Zenoh peer connecting to 127.0.0.1:port as ``identity`` (``creds`` None: no credentials)."""
    # Without credentials there is no key to listen with TLS: listen on tcp, dial ``scheme``.
    listen = [f"{scheme if creds is not None else 'tcp'}/127.0.0.1:0"]
    connect = [f"{scheme}/127.0.0.1:{port}"]
    if creds is None:
        conf = ZenohConfig(listen=listen, connect=connect, multicast_scouting=False)
    else:
        conf = ZenohConfig(listen=listen, connect=connect, multicast_scouting=False, config_file=str(SECURE_JSON5),
                           secure_dir=str(creds), identity=identity)
    return Bus(zenoh_config(conf))


def linked(bus: Bus) -> int:
    """How many Zenoh peers and routers ``bus`` has a session with."""
    info = bus.session.info
    return len(list(info.peers_zid())) + len(list(info.routers_zid()))


def pump(bus: Bus, handle: Callable[[Inbound], None], until: Callable[[], bool], timeout_s: float,
         every: Callable[[], None] | None = None) -> bool:
    """Handle ``bus``'s samples until ``until()`` or ``timeout_s``; ``every`` runs about every 0.1 s."""
    deadline = time.monotonic() + timeout_s
    while not until():
        if time.monotonic() > deadline:
            return False
        if every is not None:
            every()
        bus.drain(handle, 0.1)
    return True
