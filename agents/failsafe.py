"""When a MAVLink vehicle must hold still instead of flying the agent's command. Pure, no clock.

Hold (zero velocity) when any of these holds, in this order of report:
1. **link lost**: no HEARTBEAT from the vehicle for ``link_timeout_s`` [s, wall];
2. **telemetry stopped**: no new pose (a LOCAL_POSITION_NED with a newer timestamp) for
   ``telemetry_timeout_s`` [s, wall], with the link otherwise up;
3. **no command**: the agent has not commanded anything yet;
4. **control loop stalled**: the last command is more than ``stall_s`` old. With vehicle-clock
   ticks the age is how much older the telemetry it answered is than the newest telemetry
   [s, vehicle time] (so a lockstep sim waiting for another robot, whose clock stands still,
   never looks like a stall); with wall-clock ticks it is its wall age [s].
5. **neighbour data stale**: the agent has teammates but has heard none of them within
   ``agent.stale_s`` (it said so with its last command).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FailsafeInputs:
    """What the adapter knows at one instant."""

    now_s: float
    """Wall time now [s, monotonic]."""
    last_heartbeat_s: float
    """Wall time of the vehicle's last HEARTBEAT [s, monotonic]."""
    link_timeout_s: float
    telemetry_age_s: float
    """Wall time since the newest pose telemetry arrived [s] (inf: none yet)."""
    telemetry_timeout_s: float
    command_age_s: float | None
    """Age of the last command [s] (see 4. above for the clock; None: no command yet)."""
    stall_s: float
    peers_stale: bool


def hold_reason(f: FailsafeInputs) -> str | None:
    """Why the vehicle must hold now, or None when the agent's command may be flown."""
    if f.now_s - f.last_heartbeat_s > f.link_timeout_s:
        return f"link lost (no HEARTBEAT for {f.now_s - f.last_heartbeat_s:.1f} s)"
    if f.command_age_s is None:
        return "no command yet"
    if f.telemetry_age_s > f.telemetry_timeout_s:
        return f"telemetry stopped (no new pose for {f.telemetry_age_s:.1f} s)"
    if f.command_age_s > f.stall_s:
        return f"control loop stalled (last command {f.command_age_s:.2f} s old)"
    if f.peers_stale:
        return "neighbour data stale"
    return None
