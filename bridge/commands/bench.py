"""`p2dbm bench transport|planner`: the benchmarks of benchmarks/ (a source checkout), printed, not asserted."""
from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from planner_service.arguments import int_at_least
from planner_service.errors import UserError

BENCHES = {"transport": "bench_transport.py", "planner": "bench_planner.py"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bench", choices=sorted(BENCHES), help="which benchmark")
    parser.add_argument("--n", type=int_at_least(1), default=None, help="timed calls per measurement (default: the benchmark's own)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--preset", choices=("cpu", "paper"), default=None,
                        help="planner: time the p2dbm replan alone with this model preset")
    parser.add_argument("--vehicles", type=int_at_least(1), default=None, help="planner --preset: vehicles per scene (default 30)")
    parser.add_argument("--threads", type=int_at_least(1), default=None, help="planner: torch threads (default 1)")


def main(args: argparse.Namespace) -> int:
    path = Path(__file__).resolve().parents[2] / "benchmarks" / BENCHES[args.bench]
    if not path.is_file():
        raise UserError(f"{path} not found: benchmarks run from a source checkout")
    spec = importlib.util.spec_from_file_location(f"benchmarks_{args.bench}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    extra = [f"--{k}={getattr(args, k)}" for k in ("preset", "vehicles", "threads") if getattr(args, k) is not None]
    if extra and args.bench != "planner":
        raise UserError(f"{' '.join(extra)}: only for `p2dbm bench planner`")
    return module.main([*(["--n", str(args.n)] if args.n else []), *(["--json"] if args.json else []), *extra])
