"""The [mavlink] config section: strict keys, ranges, per-robot origins."""

from __future__ import annotations

import pytest

from agents.mavlink_vehicle import parse_vehicle
from realm_swarm.config import ConfigError, load_config


def test_defaults_and_overrides():
    cfg = load_config(None, ["mavlink.sim_autopilot=\"px4\"", "mavlink.setpoint_rate_hz=30"])
    assert cfg.mavlink.sim_autopilot == "px4" and cfg.mavlink.setpoint_rate_hz == 30.0
    assert cfg.mavlink.origin(3) == (0.0, 0.0)


def test_origins_are_per_robot():
    cfg = load_config(None, ["robots.count=2", "mavlink.origins=[[1.0, 2.0], [3.0, 4.0]]"])
    assert cfg.mavlink.origin(1) == (3.0, 4.0)
    with pytest.raises(ConfigError, match=r"mavlink\.origins"):
        load_config(None, ["robots.count=3", "mavlink.origins=[[1.0, 2.0]]"])


@pytest.mark.parametrize(("override", "name"), [
    ("mavlink.setpoint_rate_hz=5", "setpoint_rate_hz"),
    ("mavlink.link_timeout_s=0", "link_timeout_s"),
    ("mavlink.sim_obstacle_increment_deg=7", "sim_obstacle_increment_deg"),
    ("mavlink.tick_clock=\"gps\"", "tick_clock"),
    ("mavlink.sim_autopilot=\"inav\"", "sim_autopilot"),
    ("mavlink.source_system=0", "source_system"),
    ("mavlink.baud=57600", r"mavlink\.baud"),
])
def test_bad_values_and_unknown_keys_are_errors_naming_the_key(override, name):
    with pytest.raises(ConfigError, match=name):
        load_config(None, [override])


def test_vehicle_argument():
    assert parse_vehicle("sim") is None
    assert parse_vehicle("mavlink:udpout:127.0.0.1:14560") == "udpout:127.0.0.1:14560"
    assert parse_vehicle("mavlink:/dev/ttyACM0,921600") == "/dev/ttyACM0,921600"
    for bad in ("mavlink:", "px4:udp:1", "mavlink"):
        with pytest.raises(ValueError, match="--vehicle"):
            parse_vehicle(bad)
