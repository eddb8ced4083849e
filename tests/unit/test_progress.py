import io
import json

from realm_swarm.progress import MetricsTail, Progress, Snapshot, eta_s, format_line, snapshot_from_record


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_plain_lines_every_period_when_not_a_terminal():
    out, clock = io.StringIO(), Clock()
    p = Progress("run", out, period_s=5.0, clock=clock, tty=False)
    for k in range(21):
        clock.t = k * 0.5
        p.update(Snapshot(t_s=k * 1.0, duration_s=100.0, coverage=0.5, lambda2=0.25, goals_reached=1, goals_total=4))
    p.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 4  # at 0, 5 and 10 s, and the closing one
    assert "\r" not in out.getvalue()
    # 2 s of sim time per wall second since the first snapshot: 90 s left take 45 s.
    assert lines[0] == "run  t=0.0/100s  coverage 50.0%  lambda2 0.250  goals 1/4  wall 0s"
    assert lines[1] == "run  t=10.0/100s  coverage 50.0%  lambda2 0.250  goals 1/4  wall 5s  eta <= 45s"


def test_terminal_line_is_rewritten_in_place():
    out, clock = io.StringIO(), Clock()
    p = Progress("", out, clock=clock, tty=True)
    p.update(Snapshot(t_s=1.0, duration_s=None, lambda2=0.0, connected=False))
    clock.t = 1.0
    p.update(Snapshot(t_s=2.0, duration_s=None))
    p.close()
    text = out.getvalue()
    assert text.startswith("\rt=1.0s  lambda2 0.000 SPLIT") and text.endswith("\n") and text.count("\n") == 1


def test_eta_and_snapshot_from_a_metrics_record():
    assert eta_s(Snapshot(t_s=10.0, duration_s=60.0), rate=2.0) == 25.0
    assert eta_s(Snapshot(t_s=0.0, duration_s=60.0), None) is None
    assert eta_s(Snapshot(t_s=0.0, duration_s=None), 1.0) is None
    snap = snapshot_from_record({"t": 2.5, "coverage": 0.1, "true_lambda2": 1.0, "true_connected": True,
                                 "goals_reached": 2}, 10.0, 5)
    assert snap == Snapshot(2.5, 10.0, 0.1, 1.0, True, 2, 5)
    assert "goals 2/5" in format_line("x", snap, 1.0)


def test_metrics_tail_returns_only_complete_new_lines(tmp_path):
    path = tmp_path / "metrics.jsonl"
    tail = MetricsTail(path)
    assert tail.last() is None  # no file yet
    with path.open("w") as f:
        f.write(json.dumps({"t": 0.1}) + "\n" + json.dumps({"t": 0.2}) + "\n" + '{"t": 0.')
    assert tail.last() == {"t": 0.2}
    assert tail.last() is None
    with path.open("a") as f:
        f.write('3}\nnot json\n')
    assert tail.last() == {"t": 0.3}
