"""Scheduled process faults in real launches: a SIGKILLed robot is dropped, a SIGSTOPped one rejoins."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import uuid
from datetime import datetime
from pathlib import Path

from realm_swarm.fault_metrics import first_agreement_s, max_peer_age_s, reconvergence_s, team_connected
from tests.integration.procs import ROOT


def _launch(tmp: Path, scenario: str, *args: str) -> tuple[dict, list[dict]]:
    cfg = tmp / "scenario.toml"
    cfg.write_text(f'[run]\nswarm = "t{uuid.uuid4().hex[:8]}"\n' + scenario, encoding="utf-8")
    out = tmp / "run"
    # realm launch tears its own processes down (SIGINT, then SIGKILL) however the run ends.
    done = subprocess.run(
        [sys.executable, "-m", "realm_swarm.cli", "launch", str(cfg), "--out", str(out), "--no-record",
         "--no-plots", "--quiet", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=240,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    return summary, [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]


def _log_times(path: Path, text: str) -> list[float]:
    """Unix times of the log lines of ``path`` that contain ``text``."""
    return [
        datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
        for line in path.read_text().splitlines() if text in line
    ]


GOAL = "[[agent.goals]]\nrobot = 0\nx = 6.0\ny = 5.0\n"


def test_six_robots_one_sigkilled_the_others_drop_it_reconverge_and_stay_connected(tmp_path):
    summary, lines = _launch(
        tmp_path, "duration_s = 7.0\nstop_when_done = false\n[robots]\ncount = 6\n" + GOAL
        + '[[faults.signal]]\nrobot = 5\nat_s = 3.0\naction = "kill"\n', "--lockstep",
    )
    (event,) = summary["faults"]["signals"]
    assert event["action"] == "kill" and event["delivered"] and abs(event["sim_t_s"] - 3.0) < 0.25
    codes = summary["robot_exit_codes"]
    assert codes["5"] == -9
    # The others ran to the end: each reported the last tick. (Their exit code after the run can be -9
    # too: on a loaded machine a Zenoh client whose router, the sim, is gone can hang in its close and
    # is killed after the launcher's grace period; that is teardown, not this fault.)
    assert sorted(lines[-1]["lambda2_est"]) == ["0", "1", "2", "3", "4"] and lines[-1]["tick"] == 69
    assert [e["robot"] for e in summary["robots_lost"]] == [5]
    assert summary["collisions"] == 0 and summary["status"] == "completed"
    # Every other robot drops it within 2 s of wall time (the Zenoh lease is 1 s).
    logs = tmp_path / "run" / "logs"
    for i in range(5):
        gone = _log_times(logs / f"agent{i}.out", "robot 5 is gone")
        assert gone and gone[0] - event["unix_s"] < 2.0, (i, gone, event)
    # ...and within 2 s of sim time its estimate no longer counts, theirs re-converge (5 %)...
    kill_t = event["sim_t_s"]
    after = [r for r in lines if r["t"] > kill_t + 2.0]
    assert after and all(set(r["lambda2_est"]) == {"0", "1", "2", "3", "4"} for r in after)
    # The estimator restarts for the new team at once: the five agree again within the 2 s
    # (measured 0.3-0.5 s)...
    again = first_agreement_s(lines, kill_t, range(5), rel_tol=0.05)
    assert again is not None and again <= 2.0, again
    # ...and for good within the run. That can take longer than 2 s without the kill being the cause:
    # as the team moves, lambda2 and lambda3 come within 1 % of each other and the iterate needs
    # several periods to turn to the new v2, 5-13 % off meanwhile (in-process, with no fault at all,
    # at t = 4.4-5.1 s in this scenario). Measured 0.4-1.0 s in most runs, 2.2 s in one CI run;
    # asserted within the run's 3.5 s after the kill. (Tracking v2 through such a crossing would need a
    # two-vector estimator, e.g. Rayleigh-Ritz on two iterates: a change of the `est` message.)
    settle = reconvergence_s(lines, kill_t, range(5), rel_tol=0.05)
    print(f"estimates agree {again:.1f} s after the kill, for good after {settle} s")
    assert settle is not None and settle <= 3.5, settle
    # ...and the remaining team stays truly connected on every tick.
    assert all(team_connected(r, range(5)) for r in lines)


def test_a_robot_sigstopped_for_3s_is_not_used_stale_and_rejoins(tmp_path):
    # Real time: the others keep ticking while robot 3 is frozen, so its last state ages.
    # agent.stale_s = 0.5 s is below the 1 s Zenoh lease: the age limit, not liveliness, must stop its use.
    summary, lines = _launch(
        tmp_path, "duration_s = 10.0\nstop_when_done = false\n[robots]\ncount = 4\n[agent]\nstale_s = 0.5\n"
        + GOAL
        + '[[faults.signal]]\nrobot = 3\nat_s = 2.0\naction = "stop"\nfor_s = 3.0\n',
    )
    stop, cont = summary["faults"]["signals"]
    assert (stop["action"], cont["action"]) == ("stop", "cont") and stop["delivered"] and cont["delivered"]
    assert 2.5 <= cont["wall_s"] - stop["wall_s"] <= 4.0  # real time: 3 s of sim time is about 3 s frozen
    # All four ran to the end (real time: a tick's record can miss a late robot's report).
    assert {i for r in lines[-5:] for i in r["lambda2_est"]} == {"0", "1", "2", "3"}
    assert summary["status"] == "completed"
    # No robot's command could use robot 3's state when it was older than the age limit.
    assert max_peer_age_s(lines, 3) <= 0.5 + 1e-6
    assert summary["peer_age_max_s"] <= 0.5 + 1e-6
    frozen = [r for r in lines if stop["sim_t_s"] + 1.0 <= r["t"] < cont["sim_t_s"]]
    assert frozen and all("3" not in r["lambda2_est"] for r in frozen)
    assert all(not any("3" in ages for ages in r["peer_age_s"].values()) for r in frozen)
    # It rejoins: reports again, and the others use its (fresh) state again.
    back = [r for r in lines if r["t"] >= cont["sim_t_s"] + 2.0]
    assert back and sum("3" in r["lambda2_est"] for r in back) >= 0.9 * len(back)
    assert sum(any("3" in ages for ages in r["peer_age_s"].values()) for r in back) >= 0.9 * len(back)
    assert any(r["trusted"].get("3") for r in back[-5:])
    # No collision: a neighbour once drove into the frozen robot after its state had aged out (it is
    # still in the neighbour's own scan: agents go round it and never close in on it, issue 9).
    hits = [x for x in (tmp_path / "run" / "logs" / "sim.out").read_text().splitlines() if " hit " in x]
    assert summary["collisions"] == 0, hits


def test_four_robots_explore_in_real_time_through_20_percent_loss_and_50ms_delay(tmp_path):
    # The acceptance run is the office (540.6 s of sim time, 9 min here: the closing note);
    # the two rooms explore in about 31 s of wall time. Real time, so the loss and delay cost
    # exchanges within the tick rather than stretching it (missed ticks are allowed, LoS is not).
    cfg = tmp_path / "two_room.toml"
    scenario = (ROOT / "configs" / "explore_two_room.toml").read_text()
    scenario = scenario.replace('swarm = "explore-two-room"', f'swarm = "t{uuid.uuid4().hex[:8]}"')
    cfg.write_text(scenario.replace("count = 3", "count = 4").replace("duration_s = 120.0", "duration_s = 90.0"))
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "realm_swarm.cli", "launch", str(cfg), "--out", str(out), "--no-record", "--no-plots",
         "--quiet", "--set", "run.lockstep=false", "--fault", "loss:0.2", "--fault", "delay:0.05~0.02"],
        cwd=ROOT, capture_output=True, text=True, timeout=240,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert summary["faults"]["radio"] == {"loss": 0.2, "delay_s": 0.05, "jitter_s": 0.02}
    assert summary["lockstep"] is False and summary["status"] == "completed"
    # The loss is real: each robot's radio filter dropped about a fifth of its teammates' messages.
    for i in range(4):
        stats = re.findall(r"RadioStats\(admitted=(\d+), unlinked=\d+, lost=(\d+)",
                           (out / "logs" / f"agent{i}.out").read_text())
        assert stats, f"robot {i} logged no radio counts"
        admitted, lost = (int(x) for x in stats[-1])
        assert 0.12 < lost / (admitted + lost) < 0.28, (i, admitted, lost)
    assert all(r["true_connected"] for r in lines) and summary["connected_fraction"] == 1.0
    assert summary["collisions"] == 0 and summary["false_edges"] == 0
    assert summary["coverage"] >= 0.9, summary["coverage"]
