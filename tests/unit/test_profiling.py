import pstats

import pytest

from realm_swarm import profiling


def test_off_by_default_the_loop_just_runs(monkeypatch, tmp_path):
    monkeypatch.delenv(profiling.PROFILE_ENV, raising=False)
    assert profiling.profile_path("sim") is None
    assert profiling.run_maybe_profiled("sim", lambda: "completed") == "completed"
    assert list(tmp_path.iterdir()) == []


def test_with_the_variable_set_the_stats_are_written_even_when_the_loop_fails(monkeypatch, tmp_path):
    monkeypatch.setenv(profiling.PROFILE_ENV, str(tmp_path))

    def busy() -> int:
        return sum(k * k for k in range(1000))

    assert profiling.run_maybe_profiled("robot-3", busy) == sum(k * k for k in range(1000))
    stats = pstats.Stats(str(tmp_path / "robot-3.prof"))
    assert any(name == "busy" for (_, _, name) in stats.stats)  # type: ignore[attr-defined]

    def fails() -> None:
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        profiling.run_maybe_profiled("sim", fails)
    assert (tmp_path / "sim.prof").stat().st_size > 0
