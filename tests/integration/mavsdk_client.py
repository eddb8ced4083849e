"""MAVSDK (PyPI ``mavsdk`` 4.x, the C++ library) against one simulated vehicle; prints one JSON line.

``python mavsdk_client.py PORT [--offboard]``: connect with ``udpout://127.0.0.1:PORT``, wait for
the first autopilot, read position, velocity, health and armed state, arm; with ``--offboard``
(the PX4 personality) stream a 0.5 m/s north velocity, start offboard and read the velocity back.
"""

from __future__ import annotations

import json
import math
import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
from mavsdk.plugins.telemetry import Telemetry


def until(fn, timeout_s: float):
    """Poll ``fn`` until it returns something truthy or ``timeout_s`` passes; returns the last value."""
    deadline = time.monotonic() + timeout_s
    value = fn()
    while not value and time.monotonic() < deadline:
        time.sleep(0.1)
        value = fn()
    return value


def main() -> int:
    port = int(sys.argv[1])
    offboard = "--offboard" in sys.argv
    out: dict[str, object] = {}
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    out["version"] = m.version()
    out["connection"] = str(m.add_any_connection(f"udpout://127.0.0.1:{port}"))
    system = m.first_autopilot(30.0)
    out["autopilot_found"] = system is not None
    if system is None:
        print(json.dumps(out))
        return 1
    out["system_id"] = system.get_system_id()
    out["connected"] = system.is_connected()
    out["autopilot_type"] = system.autopilot_type().name
    tel = Telemetry(system)
    # Before the first LOCAL_POSITION_NED, MAVSDK reports NaN.
    pvn = until(lambda: (p := tel.position_velocity_ned()) and math.isfinite(p.position.north_m) and p, 10)
    out["north_m"], out["east_m"], out["down_m"] = pvn.position.north_m, pvn.position.east_m, pvn.position.down_m
    pos = until(lambda: (g := tel.position()) and math.isfinite(g.latitude_deg) and g, 10)
    out["latitude_deg"], out["longitude_deg"] = pos.latitude_deg, pos.longitude_deg
    health = until(lambda: (h := tel.health()).is_armable and h, 10)
    out["is_armable"] = bool(health and health.is_armable)
    out["armed_before"] = tel.armed()
    action = Action(system)
    out["arm"] = action.arm().name
    out["armed_after"] = bool(until(tel.armed, 5))
    if offboard:
        ob = Offboard(system)
        ob.set_velocity_ned(VelocityNedYaw(0.5, 0.0, 0.0, 0.0))
        out["offboard_start"] = ob.start().name
        v = until(lambda: (x := tel.position_velocity_ned().velocity).north_m_s > 0.3 and x, 10)
        out["velocity_north_m_s"] = v.north_m_s if v else None
        out["velocity_east_m_s"] = v.east_m_s if v else None
        ob.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
