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
