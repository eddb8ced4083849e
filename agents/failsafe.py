"""When a MAVLink vehicle must hold still instead of flying the agent's command. Pure, no clock.

Hold (zero velocity) when any of these holds, in this order of report:
1. **link lost**: no HEARTBEAT from the vehicle for ``link_timeout_s`` [s, wall];
2. **telemetry stopped**: no new pose (a LOCAL_POSITION_NED with a newer timestamp) for
   ``telemetry_timeout_s`` [s, wall], with the link otherwise up;
3. **no command**: the agent has not commanded anything yet;
4. **control loop stalled**: the last command answers vehicle telemetry more than ``stall_s``
   older than the newest telemetry [s, vehicle time] (so a lockstep sim that is waiting for
   another robot, whose clock stands still, never looks like a stall);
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
    telemetry_time_s: float | None
    """Vehicle time of the newest pose telemetry [s] (None: none yet)."""
    command_time_s: float | None
    """Vehicle time of the telemetry the last command answered [s] (None: no command yet)."""
    stall_s: float
    peers_stale: bool


def hold_reason(f: FailsafeInputs) -> str | None:
    """Why the vehicle must hold now, or None when the agent's command may be flown."""
    if f.now_s - f.last_heartbeat_s > f.link_timeout_s:
        return f"link lost (no HEARTBEAT for {f.now_s - f.last_heartbeat_s:.1f} s)"
    if f.command_time_s is not None and f.telemetry_age_s > f.telemetry_timeout_s:
        return f"telemetry stopped (no new pose for {f.telemetry_age_s:.1f} s)"
    if f.command_time_s is None:
        return "no command yet"
    if f.telemetry_time_s is not None and f.telemetry_time_s - f.command_time_s > f.stall_s:
        return f"control loop stalled (last command {f.telemetry_time_s - f.command_time_s:.2f} s behind the vehicle)"
    if f.peers_stale:
        return "neighbour data stale"
    return None
