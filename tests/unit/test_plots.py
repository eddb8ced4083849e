"""Plots of a run directory, rendered headless from metrics.jsonl (synthetic run, two_room world)."""

import json

import numpy as np
from PIL import Image

from realm_swarm.config import load_config, to_toml
from realm_swarm.plots.render import SIZES, render_run, snapshot_ticks
from realm_swarm.plots.series import load


def write_run(path, ticks: int = 60) -> None:
    path.mkdir()
    (path / "config.toml").write_text(to_toml(load_config(None, ["robots.count=3"])))
    with (path / "metrics.jsonl").open("w") as f:
        for k in range(ticks):
            t = 0.1 * k
            pos = {str(i): [3.0 + 0.1 * k + i, 5.0 + 0.5 * np.sin(t + i)] for i in range(3)}
            f.write(json.dumps({
                "t": t, "tick": k, "positions": pos, "true_edges": [[0, 1], [1, 2]] if k < 40 else [[0, 1]],
                "true_connected": k < 40, "true_lambda2": 1.0 if k < 40 else 0.0, "weighted_lambda2": 0.9,
                "lambda2_est": {str(i): 0.9 + 0.01 * i for i in range(3)}, "coverage": k / ticks,
                "uc_norm": {str(i): 0.01 * k for i in range(3)}, "un_norm": {"0": 0.5, "1": 0.4},
                "leader": 0 if k < 30 else 1,
            }) + "\n")
        f.write('{"t": 9.9, "tick"')  # a run cut short mid-line


def test_plots_of_a_run_dir_have_their_sizes_and_content(tmp_path):
    run = tmp_path / "run"
    write_run(run)
    paths = render_run(run)
    assert sorted(p.name for p in paths) == sorted(SIZES)
    for p in paths:
        assert p.parent == run / "plots" and p.stat().st_size > 10_000, p
        with Image.open(p) as im:
            assert im.size == SIZES[p.name]
            # Not blank: a good share of pixels differ from the background.
            px = np.asarray(im.convert("L"))
            assert (px < 200).mean() > 0.005, p.name


def test_series_reads_per_robot_fields_and_missing_values_are_nan(tmp_path):
    run = tmp_path / "run"
    write_run(run)
    s = load(run / "metrics.jsonl")
    assert s.robots == 3 and s.t_s.shape == (60,)
    assert np.isnan(s.un_norm[:, 2]).all() and s.un_norm[0, 0] == 0.5
    assert s.leader[29] == 0 and s.leader[30] == 1
    assert s.true_edges[50] == [(0, 1)]
    assert snapshot_ticks(60) == [0, 20, 39, 59]
    assert snapshot_ticks(2) == [0, 1]
