"""`p2dbm summarize DIR...`: the benchmark summary (Table I form) from results.csv files.

    p2dbm summarize results/benchmark/*/ --out results/benchmark
"""
from __future__ import annotations

import argparse
from pathlib import Path

import sumo_scenarios
from bridge.evaluate import parse_seeds
from bridge.summary import summarize
from planner_service.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dirs", nargs="+", type=Path, metavar="DIR",
                   help="folders of `p2dbm eval` (each with a results.csv), or results.csv files")
    p.add_argument("--out", type=Path, default=None, help="where summary.md and summary.png go (default: the first DIR)")
    p.add_argument("--title", default="Benchmark summary", help="heading of summary.md")
    p.add_argument("--seeds", default=None, help="only these seeds, e.g. 0-4 (a common subset of every planner)")
    p.add_argument("--scenarios", default=None,
                   help="only these scenarios: comma-separated names or scenario folders (p2dbm scenario new), or 'all'")


def main(args: argparse.Namespace) -> int:
    out = args.out or (args.dirs[0] if args.dirs[0].is_dir() else args.dirs[0].parent)

    try:
        seeds = set(parse_seeds(args.seeds)) if args.seeds else None
        scen = {sumo_scenarios.label(s) for s in sumo_scenarios.select(args.scenarios)} if args.scenarios else None
        md, png, notes = summarize(args.dirs, out, args.title, seeds, scen)
    except ValueError as e:
        raise UserError(str(e)) from None
    except OSError as e:
        raise UserError(f"cannot write the summary to {out}: {e.strerror or e}") from None
    for n in notes:
        print(f"note: {n}")
    print(md.read_text())
    print(f"-> {md}" + (f", {png}" if png else " (no chart: matplotlib is not installed)"))
    return 0
