import json
from pathlib import Path

import pytest

from realm_swarm.evaluate import SuiteError, aggregate, load_suite, run_suite


def test_eval_shows_plain_progress_lines_per_run(tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_text('[robots]\ncount = 2\n'
                        "[[agent.goals]]\nrobot = 0\nx = 4.0\ny = 6.0\n")
    suite = tmp_path / "suite.toml"
    suite.write_text('seeds = [1]\nticks = 15\n[[scenario]]\nname = "tiny"\nconfig = "s.toml"\n'
                     '[[variant]]\nname = "realm"\n')
    table = run_suite(suite, tmp_path / "out", show=True)
    assert [r["variant"] for r in table] == ["alone", "realm"]
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("[")]
    assert any(line.startswith("[1/2] tiny/alone/seed1  t=") for line in lines), err
    assert any(line.startswith("[2/2] tiny/realm/seed1  t=1.5/2s") and "goals " in line for line in lines), err
    assert "\r" not in err


def _suite(tmp_path, extra: str) -> Path:
    scenario = tmp_path / "s.toml"
    scenario.write_text('[robots]\ncount = 2\n'
                        "[[agent.goals]]\nrobot = 0\nx = 4.0\ny = 6.0\n"
                        "[[agent.goals]]\nrobot = 1\nx = 5.0\ny = 6.0\n")
    suite = tmp_path / "suite.toml"
    suite.write_text(f'seeds = [1]\nticks = 5\n{extra}[[scenario]]\nname = "tiny"\nconfig = "s.toml"\n'
                     '[[variant]]\nname = "realm"\n[[variant]]\nname = "free"\nset = ["agent.k_c=0.0"]\n')
    return suite


def test_a_named_baseline_replaces_the_automatic_robot_alone(tmp_path):
    """Robot 1 has goals too: 'alone' (robot 0 by itself) cannot run; the suite names its reference."""
    table = run_suite(_suite(tmp_path, 'baseline = "free"\n'), tmp_path / "out", show=False)
    assert [r["variant"] for r in table] == ["realm", "free"]
    assert all(r["failed"] == 0 for r in table)
    assert "time / free (max)" in (tmp_path / "out" / "table.md").read_text()


def test_an_unknown_baseline_is_refused_by_name(tmp_path):
    with pytest.raises(SuiteError, match="baseline 'nope' is not one of the variants"):
        load_suite(_suite(tmp_path, 'baseline = "nope"\n'))


def test_times_are_compared_with_the_baseline_of_the_same_seed():
    rows = [
        {"scenario": "s", "variant": v, "seed": seed, "status": "completed", "done_at_s": t, "robots": 4,
         "goals_reached": 2, "goals_total": 2, "connected_fraction": 1.0, "collisions": 0, "false_edges": 0,
         "guard_cuts": 0, "min_true_lambda2": 1.0, "coverage": 0.5, "spread_mean_m": 3.0}
        for v, seed, t in (("realm", 1, 30.0), ("free", 1, 20.0), ("realm", 2, 30.0), ("free", 2, 10.0))
    ]
    table = {r["variant"]: r for r in aggregate(rows, "free")}
    assert table["realm"]["time_vs_alone_max"] == 3.0
    assert table["free"]["time_vs_alone_max"] == 1.0


def test_a_scenario_may_cap_its_runs_itself(tmp_path):
    """A big world needs a longer cap than the suite's (the large world is not explored in 900 s)."""
    suite = _suite(tmp_path, "")
    text = suite.read_text().replace('config = "s.toml"\n', 'config = "s.toml"\nticks = 3\n')
    suite.write_text(text)
    assert load_suite(suite).scenarios[0].ticks == 3
    table = run_suite(suite, tmp_path / "out", only="realm", show=False)
    assert [r["variant"] for r in table] == ["alone", "realm"]
    summary = json.loads((tmp_path / "out" / "tiny" / "realm" / "seed1" / "summary.json").read_text())
    assert summary["ticks"] == 3
    suite.write_text(text.replace("ticks = 3\n", "ticks = 0\n"))
    with pytest.raises(SuiteError, match="scenario tiny: ticks must be a positive integer"):
        load_suite(suite)


def test_scenarios_can_be_picked_by_name_and_an_unknown_one_is_named(tmp_path):
    suite = _suite(tmp_path, "")
    text = suite.read_text().replace('[[variant]]', '[[scenario]]\nname = "other"\nconfig = "s.toml"\n[[variant]]', 1)
    suite.write_text(text)
    table = run_suite(suite, tmp_path / "out", only="free", show=False, scenarios="other")
    assert [(r["scenario"], r["variant"]) for r in table] == [("other", "alone"), ("other", "free")]
    assert not (tmp_path / "out" / "tiny").exists()
    with pytest.raises(SuiteError, match=r"no scenario\(s\) \['nope'\] in the suite \(it has \['tiny', 'other'\]\)"):
        run_suite(suite, tmp_path / "out2", show=False, scenarios="nope")


def test_time_to_90_is_compared_with_the_rate_reference_of_the_same_seed():
    rows = [
        {"scenario": "s", "variant": v, "seed": seed, "status": "completed", "done_at_s": None, "robots": 4,
         "goals_reached": 0, "goals_total": 0, "connected_fraction": 1.0, "collisions": 0, "false_edges": 0,
         "guard_cuts": 0, "min_true_lambda2": 1.0, "coverage": 0.95, "spread_mean_m": 3.0,
         "time_to_coverage_90_s": t90, "leader_speed_mean_mps": speed}
        for v, seed, t90, speed in (("realm", 1, 300.0, 0.7), ("no-connectivity", 1, 100.0, 0.8),
                                    ("realm", 2, 200.0, 0.5), ("no-connectivity", 2, 200.0, 0.8),
                                    ("realm", 3, 150.0, 0.6), ("no-connectivity", 3, None, 0.8))
    ]
    table = {r["variant"]: r for r in aggregate(rows, "alone", "no-connectivity")}
    assert table["realm"]["t90_vs_reference_mean"] == pytest.approx(2.0)  # (3 + 1) / 2; seed 3 has no reference
    assert table["no-connectivity"]["t90_vs_reference_mean"] == pytest.approx(1.0)
    assert table["realm"]["leader_speed_mean_mps"] == pytest.approx(0.6)
    assert aggregate(rows)[0]["t90_vs_reference_mean"] is None


def test_a_run_reports_its_leaders_speed_and_the_table_the_rate_against_the_reference(tmp_path):
    suite = _suite(tmp_path, 'rate_reference = "free"\n')
    suite.write_text(suite.read_text().replace("ticks = 5", "ticks = 40"))
    assert load_suite(suite).rate_reference == "free"
    run_suite(suite, tmp_path / "out", only="realm", show=False)
    summary = json.loads((tmp_path / "out" / "tiny" / "realm" / "seed1" / "summary.json").read_text())
    # Robot 0 leads to its goal 4 m away (default 1 m/s limit): it moves, never faster than the limit.
    assert 0.05 < summary["leader_speed_mean_mps"] <= 1.0 + 1e-9
    assert 0.0 <= summary["leader_slowed_fraction"] < 1.0
    head = (tmp_path / "out" / "table.md").read_text().splitlines()[0]
    assert head.endswith("| leader speed [m/s] | t90 / free |")
    suite.write_text(suite.read_text().replace('rate_reference = "free"', 'rate_reference = "nope"'))
    with pytest.raises(SuiteError, match="rate_reference 'nope' is not 'alone' or one of the variants"):
        load_suite(suite)
