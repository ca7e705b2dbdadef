"""`p2dbm eval`: planners x scenarios x seeds in parallel processes, resumable.

    p2dbm eval --planners autopilot,data_policy,sumo --scenarios all --seeds 0-19 --workers 2 --inproc --out results/calibration
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planners", default="autopilot", help="comma-separated planner names")
    p.add_argument("--scenarios", default="all", help="comma-separated scenario names, or 'all'")
    p.add_argument("--seeds", default="0-19", help="e.g. 0-19 (the benchmark) or 0,3,7")
    p.add_argument("--workers", type=int, default=2, help="parallel processes, one SUMO each")
    p.add_argument("--inproc", action="store_true", help="planners run inside the worker processes (no Zenoh)")
    p.add_argument("--out", type=Path, default=Path("runs/eval"), help="output folder")
    p.add_argument("--time-limit", type=float, default=None, metavar="S", help="override every scenario's time limit")
    p.add_argument("--checkpoint", default=None, help="checkpoint for learned planners")
    p.add_argument("--planner-kw", action="append", default=[], metavar="KEY=VALUE",
                   help="planner option, repeatable (e.g. replan_every=5 samples=4 threads=1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    import sumo_scenarios  # noqa: PLC0415
    from bridge.cli import UserError  # noqa: PLC0415
    from bridge.episode import SUMO_PLANNER  # noqa: PLC0415
    from bridge.evaluate import Job, parse_seeds, run_grid, write_results  # noqa: PLC0415
    from planner_service import planners  # noqa: PLC0415

    if not args.inproc:
        raise UserError("eval over Zenoh is not supported yet; pass --inproc (planners run in the worker processes)")
    names = [p.strip() for p in args.planners.split(",") if p.strip()]
    valid = set(planners.names()) | {SUMO_PLANNER}
    bad = [n for n in names if n not in valid]
    if bad or not names:
        raise UserError(f"unknown planner(s) {', '.join(bad) or '(none)'}; valid: {', '.join(sorted(valid))}")
    try:
        scen = sumo_scenarios.select(args.scenarios)
    except ValueError as e:
        raise UserError(str(e)) from None
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as e:
        raise UserError(str(e)) from None
    try:
        kw = tuple(sorted(planners.parse_kwargs(args.planner_kw).items()))
    except ValueError as e:
        raise UserError(str(e)) from None
    jobs = [Job(p, s, seed, args.out, args.time_limit, args.checkpoint, kw) for p in names for s in scen for seed in seeds]
    args.out.mkdir(parents=True, exist_ok=True)
    results = run_grid(jobs, args.workers, progress=not args.no_progress)
    csv_path, md_path = write_results(results, args.out)
    print(md_path.read_text())
    print(f"{len(results)} episodes -> {csv_path}, {md_path}")
    return 0
