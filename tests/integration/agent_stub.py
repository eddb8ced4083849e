"""A minimal test agent: answers every scan with a fixed velocity and records what it saw.

Not the real agent (that is ``agents/``): it exists to test the simulator process over Zenoh.
Usage: python -m tests.integration.agent_stub --swarm S --id I --vx VX --vy VY --out FILE [zenoh args]
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import threading
from types import FrameType

from realm_swarm import keys
from realm_swarm.config import ZenohConfig
from realm_swarm.messages import CmdVel, Odom, Scan, TruthMsg
from realm_swarm.transport import Bus, zenoh_config


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--swarm", required=True)
    parser.add_argument("--id", type=int, required=True)
    parser.add_argument("--vx", type=float, default=0.0)
    parser.add_argument("--vy", type=float, default=0.0)
    parser.add_argument("--out", required=True)
    parser.add_argument("--listen", action="append", default=[])
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--set", action="append", default=[])
    args = parser.parse_args()
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    conf = ZenohConfig(listen=args.listen, connect=args.connect, multicast_scouting=False)
    bus = Bus(zenoh_config(conf))
    try:
        bus.subscribe(keys.robot(args.swarm, args.id, "scan"))
        bus.subscribe(keys.robot(args.swarm, args.id, "odom"))
        bus.subscribe(keys.sim(args.swarm, "truth"))
        bus.declare_token(keys.alive(args.swarm, args.id))
        with open(args.out, "w", encoding="utf-8") as out:
            while not stop.is_set():
                try:
                    item = bus.inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                if item.key.endswith("/truth"):
                    truth = TruthMsg.from_bytes(item.payload)
                    pos = {str(i): list(p) for i, p in truth.positions.items()}
                    out.write(json.dumps({"truth": truth.tick, "positions": pos, "edges": truth.true_edges}) + "\n")
                    continue
                if item.key.endswith("/odom"):
                    odom = Odom.from_bytes(item.payload)
                    out.write(json.dumps({"odom": odom.tick, "x": odom.x_m, "y": odom.y_m}) + "\n")
                    continue
                scan = Scan.from_bytes(item.payload)
                out.write(json.dumps({
                    "scan": scan.tick, "beams": int(scan.ranges_m.size), "min": float(scan.ranges_m.min()),
                    "robot_hits": int(scan.robot_hit.sum()),
                }) + "\n")
                out.flush()
                cmd = CmdVel(args.id, scan.tick, args.vx, args.vy)
                bus.put(keys.robot(args.swarm, args.id, "cmd_vel"), cmd.to_bytes())
    finally:
        bus.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
