"""Fault injection: the [faults] section and --fault, partitions in the sim's radio, jitter, the signal schedule."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from realm_swarm.cli import all_overrides, build_parser
from realm_swarm.config import ConfigError, load_config, to_toml
from realm_swarm.fault_schedule import SignalSchedule
from realm_swarm.faults import FaultsConfig, Partition, SignalEvent, fault_overrides
from realm_swarm.messages import Link, Links
from realm_swarm.radio import RadioFilter
from realm_swarm.wire import pack
from sim_server.sim import Simulator, load_world

if TYPE_CHECKING:
    from agents.harness import InProcessTeam as InProcessTeamT

SCENARIO = """
[robots]
count = 4
[radio]
loss = 0.2
delay_s = 0.05
jitter_s = 0.02
[[radio.link]]
a = 0
b = 1
delay_s = 0.1
jitter_s = 0.03
[[faults.signal]]
robot = 2
at_s = 10.0
action = "stop"
for_s = 3.0
[[faults.signal]]
robot = 3
at_s = 20.0
action = "kill"
[[faults.partition]]
groups = [[0, 1], [2, 3]]
from_s = 5.0
until_s = 15.0
"""


def _scenario(tmp_path: Path, text: str = SCENARIO) -> Path:
    path = tmp_path / "faults.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_faults_section_is_read_strictly_and_survives_the_resolved_config(tmp_path: Path) -> None:
    cfg = load_config(_scenario(tmp_path))
    assert cfg.faults == FaultsConfig(
        [SignalEvent(2, 10.0, "stop", 3.0), SignalEvent(3, 20.0, "kill")],
        [Partition([[0, 1], [2, 3]], 5.0, 15.0)],
    )
    assert (cfg.radio.loss, cfg.radio.delay_s, cfg.radio.jitter_s) == (0.2, 0.05, 0.02)
    assert cfg.radio.link[0].jitter_s == 0.03
    again = tmp_path / "resolved.toml"
    again.write_text(to_toml(cfg), encoding="utf-8")
    assert load_config(again) == cfg


@pytest.mark.parametrize(
    ("extra", "pattern"),
    [
        ("[[faults.signal]]\nrobot = 1\nat_s = 1.0\nsignal = 9\n", r"unknown key\(s\) faults.signal\[2\].signal"),
        ("[[faults.signal]]\nrobot = 1\nat_s = 1.0\naction = \"pause\"\n", r"signal\[2\].action: must be one of"),
        ("[[faults.signal]]\nrobot = 9\nat_s = 1.0\n", r"faults.signal\[2\]: robot 9 is not in the team of 4"),
        ("[[faults.signal]]\nrobot = 1\nat_s = -1.0\n", r"at_s must be >= 0"),
        ("[[faults.signal]]\nrobot = 1\nat_s = 1.0\naction = \"kill\"\nfor_s = 2.0\n", r"for_s applies to"),
        ("[[faults.partition]]\ngroups = [[0, 1]]\nfrom_s = 1.0\nuntil_s = 2.0\n", r"at least two non-empty groups"),
        ("[[faults.partition]]\ngroups = [[0, 1], [1, 2]]\nfrom_s = 1.0\nuntil_s = 2.0\n", r"one group only"),
        ("[[faults.partition]]\ngroups = [[0], [7]]\nfrom_s = 1.0\nuntil_s = 2.0\n", r"robot\(s\) \[7\] not in"),
        ("[[faults.partition]]\ngroups = [[0], [1]]\nfrom_s = 3.0\nuntil_s = 2.0\n", r"from_s < until_s"),
        ("[faults]\nkill = 1\n", r"unknown key\(s\) faults.kill"),
    ],
)
def test_bad_fault_entries_are_errors_naming_them(tmp_path: Path, extra: str, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        load_config(_scenario(tmp_path, SCENARIO + extra))


def test_radio_jitter_is_range_checked() -> None:
    with pytest.raises(ConfigError, match=r"radio.jitter_s: must be in \[0, 60\]"):
        load_config(None, ["radio.jitter_s=-0.1"])
    with pytest.raises(ConfigError, match=r"radio.link\[0\].jitter_s"):
        load_config(None, ["radio.link=[{a = 0, b = 1, jitter_s = 100.0}]"])


def test_fault_specs_on_the_command_line_add_to_the_scenario(tmp_path: Path) -> None:
    args = build_parser().parse_args([
        "launch", str(_scenario(tmp_path)), "--fault", "kill:1@4.5", "--fault", "stop:0@2+3",
        "--fault", "partition:0/1,2@1-2.5", "--fault", "loss:0.1", "--fault", "delay:0.05~0.02",
    ])
    cfg = load_config(args.config, all_overrides(args))
    assert cfg.faults.signal == [
        SignalEvent(2, 10.0, "stop", 3.0), SignalEvent(3, 20.0, "kill"),
        SignalEvent(1, 4.5, "kill"), SignalEvent(0, 2.0, "stop", 3.0),
    ]
    assert cfg.faults.partition[1] == Partition([[0], [1, 2]], 1.0, 2.5)
    assert (cfg.radio.loss, cfg.radio.delay_s, cfg.radio.jitter_s) == (0.1, 0.05, 0.02)


@pytest.mark.parametrize("spec", ["kill:1", "stop:x@1", "kill:1@2+3", "partition:0,1@1-2", "loss:2x", "nap:1@2"])
def test_bad_fault_specs_are_errors_naming_the_spec(spec: str) -> None:
    with pytest.raises(ValueError, match=r"--fault|faults\.partition"):
        overrides = fault_overrides([spec])
        load_config(None, ["robots.count=4", *overrides])


def test_append_override_needs_lists() -> None:
    with pytest.raises(ConfigError, match=r"\+= appends a list"):
        load_config(None, ["radio.loss+=0.1"])


def test_partition_cuts_links_between_groups_only_in_its_window() -> None:
    starts = "[[2.0, 2.0], [3.0, 2.0], [2.0, 3.0], [3.0, 3.0]]"
    cfg = load_config(None, ["robots.count=4", f"robots.starts={starts}", 'radio.model="none"', "run.dt_s=0.5",
                             "faults.partition=[{groups = [[0, 1], [2]], from_s = 1.0, until_s = 2.0}]"])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
    pairs = []
    for _ in range(5):  # t = 0, 0.5, 1.0, 1.5, 2.0
        obs = sim.sense()
        pairs.append({(link.a, link.b) for link in obs.links} | set(obs.forming))  # every link forms at t = 0
        sim.advance(np.zeros((4, 2)), np.zeros(4))
    everyone = {(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)}
    assert pairs[0] == pairs[1] == pairs[4] == everyone
    # Robot 3 is in no group: it keeps its links; 0-2 and 1-2 are cut.
    assert pairs[2] == pairs[3] == {(0, 1), (0, 3), (1, 3), (2, 3)}


def test_sim_links_carry_default_and_per_link_jitter() -> None:
    cfg = load_config(None, ["robots.count=3", "robots.starts=[[2.0, 2.0], [3.0, 2.0], [2.0, 3.0]]",
                             "radio.delay_s=0.05", "radio.jitter_s=0.02",
                             "radio.link=[{a = 0, b = 2, loss = 0.5, delay_s = 0.1, jitter_s = 0.04}]"])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
    sim.sense()  # links form on the first tick
    sim.advance(np.zeros((3, 2)), np.zeros(3))
    links = {(k.a, k.b): k for k in sim.sense().links}
    assert links[(0, 1)] == Link(0, 1, 0.0, 0.05, 0.02)
    assert links[(0, 2)] == Link(0, 2, 0.5, 0.1, 0.04)


def test_links_rows_without_jitter_still_decode() -> None:
    old = pack("links", {"tick": 1, "t_s": 0.1, "model": "range", "links": [[0, 1, 0.1, 0.2]]})
    assert Links.from_bytes(old).links == (Link(0, 1, 0.1, 0.2, 0.0),)
    new = Links(1, 0.1, "range", (Link(0, 1, 0.1, 0.2, 0.03),))
    assert Links.from_bytes(new.to_bytes()) == new


def test_jittered_delays_stay_in_their_band_and_may_reorder() -> None:
    radio: RadioFilter[int] = RadioFilter(0, np.random.default_rng(1))
    radio.update(Links(0, 0.0, "range", (Link(0, 1, 0.0, 0.05, 0.02),)))
    assert radio.delays(1) and not radio.delays(2)
    for k in range(2000):
        radio.offer(1, k, k * 0.001)  # one message per ms
    assert radio.release(0.029) == []
    due = radio.next_due()
    assert due is not None and 0.030 <= due < 0.04
    out = radio.release(10.0)
    assert sorted(out) == list(range(2000))
    assert out != list(range(2000))  # +/- 20 ms on a 1 ms stream: some overtake
    # One message at a time: each delay is uniform in [30, 70] ms.
    delays = []
    for _ in range(2000):
        radio.offer(1, 0, 0.0)
        delays.append(radio.next_due())
        radio.release(1.0)
    assert 0.030 - 1e-12 <= min(delays) < 0.032 and 0.068 < max(delays) <= 0.070 + 1e-12
    assert abs(float(np.mean(delays)) - 0.05) < 0.002


def test_zero_delay_links_are_not_queued() -> None:
    radio: RadioFilter[int] = RadioFilter(0, np.random.default_rng(1))
    radio.update(Links(0, 0.0, "range", (Link(0, 1, 0.3, 0.0, 0.0),)))
    assert not radio.delays(1) and radio.next_due() is None


def test_signal_schedule_orders_events_and_adds_the_cont_of_a_timed_stop() -> None:
    faults = FaultsConfig([SignalEvent(2, 10.0, "stop", 3.0), SignalEvent(1, 4.0, "kill")])
    sched = SignalSchedule.from_config(faults)
    assert [(d.robot, d.action, d.at_s) for d in sched.pending] == [(1, "kill", 4.0), (2, "stop", 10.0),
                                                                    (2, "cont", 13.0)]
    assert sched.due(None) == [] and sched.due(3.9) == []
    (kill,) = sched.due(4.0)
    assert kill.signum == signal.SIGKILL
    sched.sent(kill, 4.0, 1.0, True)
    stop, = sched.due(10.05)
    sched.sent(stop, 10.05, 2.0, True)
    assert sched.stopped == {2} and stop.signum == signal.SIGSTOP
    cont, = sched.due(100.0)
    sched.sent(cont, 100.0, 3.0, True)
    assert sched.stopped == set() and not sched.pending
    assert [e["action"] for e in sched.events] == ["kill", "stop", "cont"]
    assert sched.events[1]["unix_s"] > 1e9
    assert {k: v for k, v in sched.events[1].items() if k != "unix_s"} == {
        "robot": 2, "action": "stop", "at_s": 10.0, "sim_t_s": 10.05, "wall_s": 2.0, "delivered": True}


def test_a_partitioned_team_stops_using_the_other_side_holds_and_rejoins_when_it_ends() -> None:
    from agents.harness import InProcessTeam

    # Robot 0 leads the team to a goal: robots near the other side hold rather than move blind.
    cfg = load_config(None, ["robots.count=4", "faults.partition=[{groups = [[0, 1], [2, 3]], from_s = 1.0, "
                                               "until_s = 3.0}]", "agent.goals=[{robot = 0, x = 6.0, y = 5.0}]",
                             "agent.start_wait_s=0.5"])
    team = InProcessTeam(cfg, load_world(cfg), seed=1)
    for _ in range(10):
        entry = team.step()
    assert all(t.trusted for t in entry.telemetry) and all(len(t.row) >= 1 for t in entry.telemetry)
    during = [team.step() for _ in range(20)]  # t = 1.0 .. 2.9
    for entry in during[1:]:
        for t in entry.telemetry:
            side = {0, 1} if t.robot_id in (0, 1) else {2, 3}
            # No edge across; the other side's last states may be used until they are stale_s old, never after.
            assert set(t.row) <= side - {t.robot_id}, (entry.obs.t_s, t.robot_id, t.row)
            assert all(age <= cfg.agent.stale_s + 1e-9 for j, age in t.peer_age_s.items() if j not in side)
            if entry.obs.t_s > 1.0 + cfg.agent.stale_s + 1e-9:
                assert set(t.peer_age_s) <= side, (entry.obs.t_s, t.robot_id, t.peer_age_s)
    assert team.sim.counters.collisions == 0
    assert sum(t.blind_holds for t in during[-1].telemetry) > 0
    for _ in range(15):
        entry = team.step()
    ref = entry.weighted_lambda2
    assert all(t.trusted and abs(t.lambda2_est - ref) / ref < 0.01 for t in entry.telemetry)
    assert any(set(t.row) - ({0, 1} if t.robot_id in (0, 1) else {2, 3}) for t in entry.telemetry)
    assert team.sim.counters.collisions == 0


def _past_a_dead_teammate(controller: str = "realm") -> tuple[InProcessTeamT, float]:
    from agents.harness import InProcessTeam

    # Robot 1's process is gone (its token too) but its body stays in the way of robot 0's goal.
    cfg = load_config(None, ["robots.count=2", "robots.starts=[[2.0, 2.0], [3.2, 2.0]]",
                             "agent.goals=[{robot = 0, x = 4.6, y = 2.0}]", "agent.start_wait_s=0.5",
                             f'agent.controller="{controller}"'])
    team = InProcessTeam(cfg, load_world(cfg), seed=1)
    team.kill(1)
    gap = np.inf
    for _ in range(100):
        entry = team.step()
        gap = min(gap, float(np.linalg.norm(entry.obs.positions[0] - entry.obs.positions[1])))
    return team, gap


def test_a_robot_goes_round_a_teammate_its_scan_sees_whose_state_is_gone() -> None:
    # Regression (issue 9): once a frozen robot's state had aged out, a neighbour drove into it.
    team, gap = _past_a_dead_teammate()
    assert team.sim.counters.collisions == 0, team.sim.counters.events
    assert gap > 2 * team.cfg.robots.radius_m + 0.2
    assert np.linalg.norm(team.sim.positions[0] - [4.6, 2.0]) < 0.5  # went round it, to the goal


def test_the_last_cut_stops_a_robot_short_of_a_teammate_its_scan_sees(monkeypatch) -> None:
    import agents.realm_control

    # Without going round it (no unheard body for the controller), only the node's last cut is left.
    monkeypatch.setattr(agents.realm_control, "unheard_body", lambda *args: None)
    team, gap = _past_a_dead_teammate()
    assert team.sim.counters.collisions == 0, team.sim.counters.events
    assert team.nodes[0].body_holds > 0 and gap > 2 * team.cfg.robots.radius_m + 0.2


def test_first_agreement_ignores_a_later_lapse_that_reconvergence_counts() -> None:
    from realm_swarm.fault_metrics import first_agreement_s, reconvergence_s

    def rec(t: float, est: float, trusted: bool = True) -> dict:
        return {"t": t, "weighted_lambda2": 1.0, "lambda2_est": {"0": est, "1": est},
                "trusted": {"0": trusted, "1": trusted}}

    records = [rec(1.0, 1.0), rec(1.1, 2.0, False), rec(1.2, 1.03), rec(1.3, 1.2), rec(1.4, 1.0), rec(1.5, 1.0)]
    assert first_agreement_s(records, 1.05, [0, 1], 0.05) == pytest.approx(0.15)
    assert reconvergence_s(records, 1.05, [0, 1], 0.05) == pytest.approx(0.35)
    assert first_agreement_s(records[:2], 1.05, [0, 1], 0.05) is None
