"""Linux network namespaces for multi-host tests: one namespace per host, joined by veth links to a bridge.

The test makes every namespace, link and address itself, with names unique to the test, and
removes them all afterwards (``lan``). Nothing touches the host's own interfaces: the hosts can
reach each other and their own loopback only. ``tc netem`` puts loss and delay on each host's
link when the kernel has it (``netem_supported``). Where it does not, ``apply_bpf_loss`` drops
packets at random in the kernel all the same: a classic-BPF ``tc`` filter in direct-action mode
on the link's egress (``clsact``), which needs neither netem nor any tc action module.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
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


_SKF_AD_RANDOM = (1 << 32) - 0x1000 + 56
"""``ld [SKF_AD_OFF + SKF_AD_RANDOM]``: a fresh random 32-bit number per packet (linux/filter.h)."""
_TC_ACT_UNSPEC, _TC_ACT_SHOT = (1 << 32) - 1, 2


def bpf_loss_program(loss_pct: float) -> str:
    """The classic-BPF program, in ``tc``'s ``bytecode`` syntax, that drops ``loss_pct`` % of packets.

    A = random; if A >= threshold the packet goes on (TC_ACT_UNSPEC), else it is dropped
    (TC_ACT_SHOT). The threshold is ``loss_pct`` % of 2^32.
    """
    if not 0.0 <= loss_pct <= 100.0:
        raise ValueError(f"loss_pct must be within 0..100, got {loss_pct}")
    threshold = min(round(loss_pct / 100.0 * (1 << 32)), (1 << 32) - 1)
    ops = [(0x20, 0, 0, _SKF_AD_RANDOM),  # BPF_LD | BPF_W | BPF_ABS
           (0x35, 0, 1, threshold),       # BPF_JMP | BPF_JGE | BPF_K: pass if A >= threshold
           (0x06, 0, 0, _TC_ACT_UNSPEC),  # BPF_RET: go on
           (0x06, 0, 0, _TC_ACT_SHOT)]    # BPF_RET: drop
    return ",".join([str(len(ops))] + [" ".join(map(str, op)) for op in ops])


def _tc(host: Host, args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(host.command(["tc", *args]), capture_output=True, text=True, timeout=30)


def apply_bpf_loss(host: Host, loss_pct: float) -> None:
    """Kernel packet loss of ``loss_pct`` % on everything ``host`` sends onto the LAN, without netem.

    RuntimeError naming the failing ``tc`` command when the kernel refuses it.
    """
    if shutil.which("tc") is None:
        raise RuntimeError("the 'tc' command is not installed")
    steps = [["qdisc", "replace", "dev", host.device, "clsact"],
             ["filter", "replace", "dev", host.device, "egress", "pref", "1", "handle", "1", "bpf", "da",
              "bytecode", bpf_loss_program(loss_pct)]]
    for args in steps:
        done = _tc(host, args)
        if done.returncode != 0:
            raise RuntimeError(f"tc {' '.join(args)}: {done.stderr.strip()}")


def bpf_loss_supported(host: Host) -> str | None:
    """None if ``apply_bpf_loss`` works on ``host``'s link, else why not (the link is left clean)."""
    try:
        apply_bpf_loss(host, 0.0)
    except RuntimeError as exc:
        return str(exc)
    finally:
        _tc(host, ["qdisc", "del", "dev", host.device, "clsact"])
    return None


_PROBE_RX = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind((sys.argv[1], int(sys.argv[2])))
print("ready", flush=True)
# The sender is a fresh interpreter in another namespace: on a loaded machine its first datagram
# can come seconds after "ready". Wait long for the first one; then stop at the sender's end
# marker (sent 20 times) or after 10 quiet seconds (a sender descheduled for a second must not
# end the count early).
s.settimeout(float(sys.argv[3]))
got = set()
try:
    while True:
        data = s.recv(64)
        if data == b"end":
            break
        if not data.startswith(b"w"):
            got.add(data)
        s.settimeout(10.0)
except socket.timeout:
    pass
print(len(got), flush=True)
"""

_PROBE_TX = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
# Uncounted warm-up datagrams first, so the neighbour (ARP) lookup, itself lossy, is done before
# the counted ones: otherwise a lost ARP request drops everything sent in the second it waits.
for k in range(30):
    s.sendto(b"w%d" % k, (sys.argv[1], int(sys.argv[2])))
    time.sleep(0.1)
for k in range(int(sys.argv[3])):
    s.sendto(str(k).encode(), (sys.argv[1], int(sys.argv[2])))
    time.sleep(0.0002)
for k in range(20):
    s.sendto(b"end", (sys.argv[1], int(sys.argv[2])))
    time.sleep(0.01)
"""


def measured_loss(src: Host, dst: Host, packets: int = 2000, port: int = 9911, first_wait_s: float = 30.0) -> float:
    """The fraction of ``packets`` UDP datagrams sent from ``src`` that ``dst`` did not receive.

    The receiver waits up to ``first_wait_s`` for the first datagram (the sender's start-up), then
    stops at the sender's end marker or after 10 quiet seconds.
    """
    rx = subprocess.Popen(dst.command([sys.executable, "-c", _PROBE_RX, dst.address, str(port), str(first_wait_s)]),
                          stdout=subprocess.PIPE, text=True)
    try:
        assert rx.stdout is not None
        if rx.stdout.readline().strip() != "ready":
            raise RuntimeError("the loss probe's receiver did not start")
        subprocess.run(src.command([sys.executable, "-c", _PROBE_TX, dst.address, str(port), str(packets)]),
                       check=True, timeout=60)
        out, _ = rx.communicate(timeout=first_wait_s + 30)
    finally:
        if rx.poll() is None:
            rx.kill()
            rx.wait()
    return 1.0 - int(out.strip()) / packets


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
