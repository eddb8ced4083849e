"""Helpers for the MAVLink integration tests: UDP ports, a cuttable UDP relay, a MAVLink parser."""

from __future__ import annotations

import random
import select
import socket
import threading
import time
from dataclasses import dataclass, field

from realm_swarm.mavlink_link import mavlink


def free_udp_base(count: int) -> int:
    """A base port such that UDP ports base..base+count-1 on 127.0.0.1 were all free a moment ago."""
    for _ in range(200):
        base = random.randint(20000, 60000 - count)
        socks = []
        try:
            for k in range(count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no run of free UDP ports found")


def parser() -> object:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


@dataclass
class Seen:
    t: float
    msg: object


@dataclass
class Relay:
    """Agent <-> relay (front, where the agent's udpout points) <-> vehicle port. ``cut`` drops vehicle -> agent."""

    vehicle_port: int
    front: socket.socket = field(init=False)
    back: socket.socket = field(init=False)
    agent_addr: tuple[str, int] | None = None
    cut: threading.Event = field(default_factory=threading.Event)
    from_agent: list[Seen] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self._parser = parser()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.front.getsockname()[1])

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.front, self.back], [], [], 0.05)
            for s in ready:
                data, addr = s.recvfrom(65535)
                if s is self.front:
                    self.agent_addr = addr
                    msgs = self._parser.parse_buffer(data) or []
                    now = time.monotonic()
                    with self._lock:
                        self.from_agent += [Seen(now, m) for m in msgs]
                    self.back.sendto(data, ("127.0.0.1", self.vehicle_port))
                elif not self.cut.is_set() and self.agent_addr is not None:
                    self.front.sendto(data, self.agent_addr)

    def inject(self, data: bytes) -> None:
        """Send raw bytes to the agent as if from the vehicle."""
        assert self.agent_addr is not None
        self.front.sendto(data, self.agent_addr)

    def setpoints(self, since: float = 0.0) -> list[Seen]:
        with self._lock:
            return [s for s in self.from_agent
                    if s.t >= since and s.msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.front.close()
        self.back.close()
