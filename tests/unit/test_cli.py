import subprocess
import sys

from realm_swarm.cli import build_parser


def test_realm_entry_point_prints_version():
    out = subprocess.run(
        [sys.executable, "-m", "realm_swarm.cli", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.startswith("realm-swarm ")


def test_unknown_subcommand_is_an_error():
    proc = subprocess.run([sys.executable, "-m", "realm_swarm.cli", "fly"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "invalid choice" in proc.stderr


def test_parser_knows_bench():
    args = build_parser().parse_args(["bench"])
    assert args.command == "bench"


def test_parser_knows_viz_status_and_plot():
    import pytest

    parser = build_parser()
    args = parser.parse_args(["viz", "--swarm", "demo", "--connect", "tcp/127.0.0.1:7447", "--save", "x.rrd"])
    assert (args.swarm, args.connect, args.save, args.spawn) == ("demo", ["tcp/127.0.0.1:7447"], "x.rrd", False)
    assert parser.parse_args(["viz", "--connect-viewer", "rerun+http://127.0.0.1:9876/proxy"]).connect_viewer
    with pytest.raises(SystemExit):
        parser.parse_args(["viz", "--save", "x.rrd", "--spawn"])  # one sink at a time
    assert parser.parse_args(["status", "--once", "--swarm", "s"]).once
    assert parser.parse_args(["plot", "runs/demo", "--picture", "docs/x.png"]).picture == "docs/x.png"
    assert parser.parse_args(["launch", "--no-record", "--no-plots", "--quiet"]).no_record


def test_realm_plot_of_a_missing_run_dir_fails_cleanly(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "realm_swarm.cli", "plot", str(tmp_path / "nope")],
                          capture_output=True, text=True)
    assert proc.returncode == 1 and "realm plot:" in proc.stderr and "Traceback" not in proc.stderr
