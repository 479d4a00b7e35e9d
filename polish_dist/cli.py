"""The ``polish-dist`` command line. Each subcommand is a thin layer over the Python API, and
each owns its flags: its module under ``polish_dist/commands/`` registers it."""

from __future__ import annotations

import argparse
import sys

from polish_dist.commands import (ablation, baselines, bench_cluster, bench_expert, figures,
                                  policies, run)
from polish_dist.errors import PolishError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="polish-dist",
        description="POLISH (Policy Optimization by Local Improvement through Search) on Ray.")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in (run, policies, baselines, figures, ablation):
        command.register(sub)
    bench = sub.add_parser("bench", help="benchmarks that print their figures")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    for group in (bench_expert, bench_cluster):
        group.register(bench_sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from polish_dist.runtime import one_torch_thread

    one_torch_thread()
    try:
        return int(args.func(args) or 0)
    except PolishError as exc:
        print(f"polish-dist: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("polish-dist: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
