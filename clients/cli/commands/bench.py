"""``handover bench NAME``: run one benchmark from ``handover.bench`` and print its JSON."""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys

from handover import bench as _bench_pkg
from handover.bench.machine import machine_info
from handover.errors import ValidationError

NAME = "bench"
HELP = "run a benchmark and print its figures (JSON with --json)"

_NOT_BENCHMARKS = {"machine", "stats"}


def available() -> list[str]:
    """Names of the benchmarks shipped in ``handover.bench``."""
    return sorted(m.name for m in pkgutil.iter_modules(_bench_pkg.__path__)
                  if not m.name.startswith("_") and m.name not in _NOT_BENCHMARKS)


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", help="benchmark to run: " + ", ".join(available()))
    parser.add_argument("--json", action="store_true", help="print the result as JSON only")
    parser.add_argument("rest", nargs=argparse.REMAINDER,
                        help="options passed to the benchmark (see handover bench NAME -- --help)")


def run(args: argparse.Namespace) -> int:
    if args.name not in available():
        raise ValidationError(
            f"unknown benchmark '{args.name}'; available: {', '.join(available())}",
            field="name", value=args.name)
    module = importlib.import_module(f"{_bench_pkg.__name__}.{args.name}")
    # argparse hands everything after NAME to the benchmark, --json included
    rest = [a for a in args.rest if a not in ("--", "--json")]
    args.json = args.json or "--json" in args.rest
    result = module.run(rest, progress=None if args.json else sys.stderr)
    result = {"benchmark": args.name, "machine": machine_info(), **result}
    print(json.dumps(result, indent=2))
    return 0
