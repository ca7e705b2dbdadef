"""`p2dbm collect`: training data from a driver (default data_policy), resumable.

    p2dbm collect --planner data_policy --seeds 1000- --samples 20000 --val-samples 2000 --workers 2 --out data/collect
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import sumo_scenarios
from bridge.collect import MIN_TRAIN_SEED, collect
from planner_service import planners
from planner_service.arguments import int_at_least
from planner_service.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planner", default="data_policy",
                   help="the driver that generates the data; a comma list alternates drivers by seed")
    p.add_argument("--seeds", default="1000-", help="first seed, as 'N-' (seeds N, N+1, ... until enough samples)")
    p.add_argument("--samples", type=int, default=20000, help="training scenes to collect (0.5 s apart)")
    p.add_argument("--val-samples", type=int, default=None, help="validation scenes (default: samples / 10)")
    p.add_argument("--scenarios", default="all",
                   help="comma-separated scenario names or scenario folders (p2dbm scenario new), or 'all'")
    p.add_argument("--workers", type=int_at_least(1), default=2, help="parallel processes, one SUMO each")
    p.add_argument("--variants", action="store_true",
                   help="per episode, draw the benchmark route or one of sumo_scenarios/variants.toml (seeded)")
    p.add_argument("--planner-kw", action="append", default=[], metavar="KEY=VALUE",
                   help="option of the driver, repeatable (e.g. threads=1 for a search planner on several workers)")
    p.add_argument("--out", type=Path, default=Path("data/collect"))


def main(args: argparse.Namespace) -> int:
    bad = [p for p in args.planner.split(",") if p not in planners.names()]
    if bad:
        raise UserError(f"unknown planner {bad[0]!r}; valid: {', '.join(planners.names())}")
    spec = args.seeds.rstrip("-").split("-")[0]
    if not spec.isdigit() or int(spec) < MIN_TRAIN_SEED:
        raise UserError(f"--seeds must start at an integer >= {MIN_TRAIN_SEED} (0-19 are the benchmark), got {args.seeds!r}")
    try:
        scen = sumo_scenarios.select(args.scenarios)
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.samples < 1:
        raise UserError("--samples must be >= 1")
    try:
        for name in args.planner.split(","):  # typed and checked first: one line naming the option
            planners.parse_options(name, args.planner_kw)
        kw = planners.parse_kwargs(args.planner_kw)
        for name in args.planner.split(","):
            planners.make(name, **kw)  # a bad option fails here, not in every worker
    except (TypeError, ValueError) as e:
        raise UserError(f"--planner-kw: {e}") from None
    val = args.val_samples if args.val_samples is not None else max(1, args.samples // 10)
    cmd = "p2dbm collect " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    m = collect(args.planner, scen, int(spec), args.samples, val, args.out, args.workers, cmd, args.variants,
                tuple(sorted(kw.items())))
    print(f"train: {m['train']['scenes']} scenes in {m['train']['episodes']} episodes; "
          f"val: {m['val']['scenes']} scenes in {m['val']['episodes']} episodes -> {args.out}")
    return 0
