"""The ``realm`` command: one entry point, a subcommand per role."""

from __future__ import annotations

import argparse
import sys

from realm_swarm import __version__


def _bench(_: argparse.Namespace) -> int:
    from realm_swarm import bench

    bench.run()
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Argument parser for every subcommand."""
    parser = argparse.ArgumentParser(prog="realm", description="Line-of-sight keeping multi-robot runtime.")
    parser.add_argument("--version", action="version", version=f"realm-swarm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="time the math core against its baselines and print a table")
    bench.set_defaults(func=_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; returns the exit code."""
    args = build_parser().parse_args(argv)
    code: int = args.func(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
