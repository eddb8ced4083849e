"""Receive cost per Zenoh sample, by mechanism: two real processes on loopback.

``python -m realm_swarm.bench_rx``: a publisher process sends ``--rate`` samples per second,
spread over ``--keys`` keys (``bench/robot/<k>/state``), each ``--size`` bytes; a subscriber
process receives them with one mechanism and hands each payload to its main thread, which
only counts it. The subscriber's CPU (all its threads, user + system) per sample is the
receive cost; an idle run of the same mechanism (no publisher) gives the floor it costs
just to wait, which is subtracted.

Mechanisms (``--mech``):
- ``queue``: our ``Bus`` (Python callback, zenoh's default indirect dispatch thread, ``queue.Queue``).
- ``direct``: the same callback run on zenoh's own thread (``handlers.Callback(indirect=False)``).
- ``deque``: direct callback appending ``(key, bytes)`` to a ``collections.deque`` and setting an
  ``Event`` only when the main thread waits.
- ``fifo`` / ``ring``: zenoh's ``FifoChannel`` / ``RingChannel``, polled with ``try_recv`` by the
  main thread (``--poll-ms`` sleep when every channel is empty).
- ``fifo-recv``: one wildcard ``FifoChannel`` drained by a blocking ``recv`` on the main thread.
"""

from __future__ import annotations

import argparse
import collections
import json
import queue
import resource
import subprocess
import sys
import threading
import time
from typing import Any

import zenoh

MECHS = ("queue", "direct", "deque", "fifo", "ring", "fifo-recv")


def _conf(listen: str | None, connect: str | None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
    return conf


def _cpu() -> tuple[float, int, int]:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime, ru.ru_nvcsw, ru.ru_nivcsw


def publish(endpoint: str, rate: float, keys: int, size: int, duration_s: float) -> int:
    """Send ``rate`` samples/s round-robin over ``keys`` keys for ``duration_s``; returns the count."""
    session = zenoh.open(_conf(None, endpoint))
    try:
        pubs = [session.declare_publisher(f"bench/robot/{k}/state") for k in range(keys)]
        payload = bytes(size)
        time.sleep(1.0)  # let the subscriber's interest arrive
        period = 1.0 / rate
        n = 0
        start = time.monotonic()
        while (now := time.monotonic()) - start < duration_s:
            due = start + n * period
            if now < due:
                time.sleep(due - now)
            pubs[n % keys].put(payload)
            n += 1
        return n
    finally:
        session.close()  # type: ignore[no-untyped-call]


def subscribe(
    endpoint: str, mech: str, keys: int, per_key: bool, duration_s: float, poll_ms: float
) -> dict[str, object]:
    """Receive with ``mech`` for ``duration_s`` after the first sample (or idle); returns counts and CPU."""
    session = zenoh.open(_conf(endpoint, None))
    exprs = [f"bench/robot/{k}/state" for k in range(keys)] if per_key else ["bench/robot/*/state"]
    got = 0
    nbytes = 0
    subs: list[Any] = []
    try:
        if mech in ("queue", "direct"):
            inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()
            lock = threading.Lock()
            counts: collections.Counter[str] = collections.Counter()

            def on_sample(sample: zenoh.Sample) -> None:
                key = str(sample.key_expr)
                payload = sample.payload.to_bytes()
                with lock:
                    counts[key] += 1
                inbox.put((key, payload))

            handler = on_sample if mech == "queue" else zenoh.handlers.Callback(on_sample, indirect=False)
            subs = [session.declare_subscriber(e, handler) for e in exprs]
            t0 = c0 = None
            while True:
                try:
                    _, payload = inbox.get(timeout=0.1)
                except queue.Empty:
                    payload = None
                if t0 is None and (payload is not None or duration_s < 0):
                    t0, c0 = time.monotonic(), _cpu()
                if payload is not None:
                    got += 1
                    nbytes += len(payload)
                if t0 is not None and time.monotonic() - t0 >= abs(duration_s):
                    break
        elif mech == "deque":
            items: collections.deque[tuple[str, bytes]] = collections.deque()
            wake = threading.Event()
            waiting = [False]

            def on_sample_d(sample: zenoh.Sample) -> None:
                items.append((str(sample.key_expr), sample.payload.to_bytes()))
                if waiting[0]:
                    wake.set()

            subs = [session.declare_subscriber(e, zenoh.handlers.Callback(on_sample_d, indirect=False)) for e in exprs]
            t0 = c0 = None
            while True:
                if not items:
                    waiting[0] = True
                    if not items:
                        wake.wait(0.1)
                    waiting[0] = False
                    wake.clear()
                n0 = got
                while items:
                    _, payload = items.popleft()
                    got += 1
                    nbytes += len(payload)
                if t0 is None and (got > n0 or duration_s < 0):
                    t0, c0 = time.monotonic(), _cpu()
                if t0 is not None and time.monotonic() - t0 >= abs(duration_s):
                    break
        elif mech in ("fifo", "ring"):
            chan = zenoh.handlers.FifoChannel if mech == "fifo" else zenoh.handlers.RingChannel
            subs = [session.declare_subscriber(e, chan(256)) for e in exprs]
            t0 = c0 = None
            while True:
                n0 = got
                for sub in subs:
                    while (sample := sub.try_recv()) is not None:
                        str(sample.key_expr)
                        got += 1
                        nbytes += len(sample.payload.to_bytes())
                if t0 is None and (got > n0 or duration_s < 0):
                    t0, c0 = time.monotonic(), _cpu()
                if t0 is not None and time.monotonic() - t0 >= abs(duration_s):
                    break
                if got == n0:
                    time.sleep(poll_ms / 1e3)
        elif mech == "fifo-recv":
            fifo: Any = session.declare_subscriber("bench/robot/*/state", zenoh.handlers.FifoChannel(256))
            subs = [fifo]
            t0 = c0 = None
            while True:  # recv() has no timeout: this mechanism is only run with traffic
                sample = fifo.recv()
                str(sample.key_expr)
                if t0 is None:
                    t0, c0 = time.monotonic(), _cpu()
                got += 1
                nbytes += len(sample.payload.to_bytes())
                if time.monotonic() - t0 >= abs(duration_s):
                    break
        else:
            raise ValueError(mech)
        c1 = _cpu()
        wall = time.monotonic() - (t0 or time.monotonic())
        assert c0 is not None
        return {"mech": mech, "received": got, "bytes": nbytes, "wall_s": wall, "cpu_s": c1[0] - c0[0],
                "vcsw": c1[1] - c0[1], "ivcsw": c1[2] - c0[2]}
    finally:
        for s in subs:
            s.undeclare()
        session.close()  # type: ignore[no-untyped-call]


def main(argv: list[str] | None = None) -> int:
    """Run every mechanism (or ``--mech``) loaded and idle; print CPU per sample [us]."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--role", choices=("pub", "sub", "both"), default="both")
    ap.add_argument("--mech", choices=MECHS, action="append")
    ap.add_argument("--rate", type=float, default=400.0, help="samples per second")
    ap.add_argument("--keys", type=int, default=16)
    ap.add_argument("--size", type=int, default=1500, help="payload bytes")
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--per-key", action="store_true", help="one subscriber per key instead of a wildcard")
    ap.add_argument("--poll-ms", type=float, default=1.0)
    ap.add_argument("--port", type=int, default=7711)
    ap.add_argument("--idle", action="store_true", help="(sub) measure waiting with no traffic")
    a = ap.parse_args(argv)
    endpoint = f"tcp/127.0.0.1:{a.port}"
    if a.role == "pub":
        print(publish(endpoint, a.rate, a.keys, a.size, a.duration + 2.0))
        return 0
    if a.role == "sub":
        print(json.dumps(subscribe(endpoint, a.mech[0], a.keys, a.per_key, -a.duration if a.idle else a.duration,
                                   a.poll_ms)))
        return 0
    print(f"{'mechanism':<10} {'subs':>8} {'rate/s':>7} {'recv':>6} {'CPU us/msg':>11} {'idle us/s':>10} "
          f"{'csw/msg':>8}")
    for mech in a.mech or MECHS:
        common = ["--keys", str(a.keys), "--duration", str(a.duration), "--poll-ms", str(a.poll_ms),
                  "--port", str(a.port), "--mech", mech] + (["--per-key"] if a.per_key else [])
        me = [sys.executable, "-m", "realm_swarm.bench_rx"]
        if mech == "fifo-recv":  # a blocking recv costs nothing while it waits
            idle = {"cpu_s": 0.0, "wall_s": 1.0}
        else:
            idle = json.loads(subprocess.run([*me, "--role", "sub", "--idle", *common], capture_output=True,
                                             text=True, check=True).stdout.strip().splitlines()[-1])
        sub = subprocess.Popen([*me, "--role", "sub", *common], stdout=subprocess.PIPE, text=True)
        time.sleep(0.5)
        pub = subprocess.run([*me, "--role", "pub", "--rate", str(a.rate), "--size", str(a.size), *common],
                             capture_output=True, text=True, check=True)
        out, _ = sub.communicate(timeout=60)
        r = json.loads(out.strip().splitlines()[-1])
        idle_rate = idle["cpu_s"] / max(idle["wall_s"], 1e-9)
        per_msg = (r["cpu_s"] - idle_rate * r["wall_s"]) / max(r["received"], 1) * 1e6
        csw = (r["vcsw"] + r["ivcsw"]) / max(r["received"], 1)
        print(f"{mech:<10} {'per-key' if a.per_key else 'wildcard':>8} {a.rate:>7.0f} {r['received']:>6} "
              f"{per_msg:>11.1f} {idle_rate * 1e6:>10.0f} {csw:>8.2f}", flush=True)
        del pub
    return 0


if __name__ == "__main__":
    sys.exit(main())
