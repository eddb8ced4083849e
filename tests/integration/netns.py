"""Linux network namespaces for multi-host tests: one namespace per host, joined by veth links to a bridge.

The test makes every namespace, link and address itself, with names unique to the test, and
removes them all afterwards (``lan``). Nothing touches the host's own interfaces: the hosts can
reach each other and their own loopback only. ``tc netem`` puts loss and delay on each host's
link when the kernel has it (``netem_supported``).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import uuid
from collections.abc import Iterator
from dataclasses import dataclass


class NetnsUnavailable(RuntimeError):
    """Namespaces cannot be made here (not root, no ``ip``, no kernel support); the text says why."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")
    return done


@dataclass(frozen=True)
class Host:
    """One namespace: its name, its address on the test LAN, and its interface there."""

    netns: str
    address: str
    device: str

    def command(self, args: list[str]) -> list[str]:
        """``args`` run inside this namespace."""
        return ["ip", "netns", "exec", self.netns, *args]


def check_available() -> None:
    """NetnsUnavailable with the reason when this machine cannot make namespaces for a test."""
    if os.geteuid() != 0:
        raise NetnsUnavailable("network namespaces need root")
    if shutil.which("ip") is None:
        raise NetnsUnavailable("the 'ip' command (iproute2) is not installed")
    probe = f"rsp{uuid.uuid4().hex[:8]}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        raise NetnsUnavailable(f"ip netns add failed: {made.stderr.strip()}")
    _ip("netns", "del", probe, check=False)


def netem_supported(host: Host) -> str | None:
    """None if ``tc netem`` works on ``host``'s link, else why not."""
    if shutil.which("tc") is None:
        return "the 'tc' command is not installed"
    done = subprocess.run(host.command(["tc", "qdisc", "replace", "dev", host.device, "root", "netem", "delay", "0ms"]),
                          capture_output=True, text=True, timeout=30)
    if done.returncode != 0:
        return f"tc netem is not available in this kernel ({done.stderr.strip()})"
    subprocess.run(host.command(["tc", "qdisc", "del", "dev", host.device, "root"]), capture_output=True, timeout=30)
    return None


def apply_netem(host: Host, loss_pct: float, delay_ms: float = 0.0, jitter_ms: float = 0.0) -> None:
    """Loss and delay on everything ``host`` sends onto the LAN."""
    delay = ["delay", f"{delay_ms}ms", f"{jitter_ms}ms"] if delay_ms or jitter_ms else []
    subprocess.run(host.command(["tc", "qdisc", "replace", "dev", host.device, "root", "netem", "loss",
                                 f"{loss_pct}%", *delay]), check=True, capture_output=True, timeout=30)


@contextlib.contextmanager
def lan(count: int) -> Iterator[list[Host]]:
    """``count`` namespaces on one bridged /24, each with loopback up; all removed on exit.

    NetnsUnavailable when they cannot be made. The caller ends its processes in them first.
    """
    check_available()
    tag = uuid.uuid4().hex[:6]
    hub = f"rs{tag}h"
    subnet = f"10.{200 + int(tag[:2], 16) % 50}.{int(tag[2:4], 16)}"
    made: list[str] = []
    hosts: list[Host] = []
    try:
        _ip("netns", "add", hub)
        made.append(hub)
        _ip("-n", hub, "link", "add", "br0", "type", "bridge")
        _ip("-n", hub, "link", "set", "br0", "up")
        for k in range(count):
            ns, dev, peer = f"rs{tag}n{k}", f"rs{tag}v{k}", f"rs{tag}p{k}"
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("link", "add", dev, "netns", ns, "type", "veth", "peer", "name", peer, "netns", hub)
            _ip("-n", hub, "link", "set", peer, "master", "br0")
            _ip("-n", hub, "link", "set", peer, "up")
            address = f"{subnet}.{k + 1}"
            _ip("-n", ns, "addr", "add", f"{address}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            hosts.append(Host(ns, address, dev))
        yield hosts
    finally:
        # Deleting a namespace destroys the veth ends in it, and with them their peers.
        for ns in reversed(made):
            _ip("netns", "del", ns, check=False)


def exists(netns: str) -> bool:
    """Whether namespace ``netns`` exists."""
    return any(line.split()[0] == netns for line in _ip("netns", "list", check=False).stdout.splitlines() if line)
