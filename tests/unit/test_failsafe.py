"""When the adapter holds: link lost, telemetry stopped, no command, stalled loop, stale neighbours."""

from __future__ import annotations

import math

from agents.failsafe import FailsafeInputs, hold_reason


def inputs(**kw) -> FailsafeInputs:
    base = dict(now_s=100.0, last_heartbeat_s=99.5, link_timeout_s=3.0, telemetry_age_s=0.05,
                telemetry_timeout_s=1.5, command_age_s=0.1, stall_s=0.5, peers_stale=False)
    base.update(kw)
    return FailsafeInputs(**base)


def test_healthy_link_and_loop_fly_the_command():
    assert hold_reason(inputs()) is None


def test_no_heartbeat_for_the_timeout_is_link_lost():
    assert hold_reason(inputs(last_heartbeat_s=96.9)).startswith("link lost")
    assert hold_reason(inputs(last_heartbeat_s=-math.inf)).startswith("link lost")


def test_telemetry_that_stops_holds_even_with_heartbeats():
    assert hold_reason(inputs(telemetry_age_s=2.0)).startswith("telemetry stopped")


def test_nothing_commanded_yet_holds():
    assert hold_reason(inputs(command_age_s=None)) == "no command yet"


def test_an_old_command_is_a_stall():
    assert hold_reason(inputs(command_age_s=0.6)).startswith("control loop stalled")
    assert hold_reason(inputs(command_age_s=0.4)) is None


def test_stale_neighbours_hold():
    assert hold_reason(inputs(peers_stale=True)) == "neighbour data stale"


def test_link_loss_is_reported_first():
    f = inputs(last_heartbeat_s=0.0, command_age_s=None, peers_stale=True)
    assert hold_reason(f).startswith("link lost")
