from realm_swarm.evaluate import run_suite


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
