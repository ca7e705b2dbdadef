"""`p2dbm eval`: planners x scenarios x seeds in parallel, resumable; planners served over
Zenoh (default) or in the worker processes (--inproc); a process pool or Ray (--backend ray).

    p2dbm eval --planners autopilot,data_policy,sumo --scenarios all --seeds 0-19 --workers 2 --inproc --out results/calibration
    p2dbm eval --planners pdm,gpu_p2dbm --seeds 0-19 --out runs/sweep      # gpu_p2dbm: an alive `p2dbm serve --name`
    p2dbm eval --planners pdm --backend ray --ray-address auto --inproc --out runs/ray
"""
from __future__ import annotations

import argparse
import contextlib
import json
from pathlib import Path

import sumo_scenarios
from bridge import client
from bridge.episode import SUMO_PLANNER
from bridge.evaluate import REMOTE_TIMEOUT_S, Job, ZenohLink, parse_seeds, run_grid, served_planners, write_results
from planner_service import planners, transport
from planner_service.arguments import int_at_least
from planner_service.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planners", default="autopilot",
                   help="comma-separated planner names: registered planners, or names of alive `p2dbm serve` instances")
    p.add_argument("--scenarios", default="all",
                   help="comma-separated scenario names or scenario folders (p2dbm scenario new), or 'all'")
    p.add_argument("--seeds", default="0-19", help="e.g. 0-19 (the benchmark) or 0,3,7")
    p.add_argument("--workers", type=int_at_least(1), default=2, help="parallel episodes, one SUMO each")
    p.add_argument("--inproc", action="store_true", help="planners run inside the worker processes (no Zenoh)")
    p.add_argument("--no-spawn", action="store_true",
                   help="over Zenoh: use alive planners only, never start `p2dbm serve`")
    p.add_argument("--backend", choices=("process", "ray"), default="process",
                   help="process: a local pool of spawned processes; ray: one Ray task per episode")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="--backend ray: a running cluster (e.g. auto or ray://HOST:10001); default: a local Ray")
    p.add_argument("--out", type=Path, default=Path("runs/eval"), help="output folder")
    p.add_argument("--time-limit", type=float, default=None, metavar="S", help="override every scenario's time limit")
    p.add_argument("--checkpoint", default=None, help="checkpoint for learned planners")
    p.add_argument("--no-feedforward", action="store_true",
                   help="the PID stage ignores the plan's speed profile (an ablation; recorded in episode.json)")
    p.add_argument("--planner-kw", action="append", default=[], metavar="KEY=VALUE",
                   help="planner option, repeatable (e.g. replan_every=5 samples=4 threads=1)")
    p.add_argument("--timeout-s", type=float, default=None, metavar="S",
                   help="over Zenoh: a planner that does not answer within this is hung (default 60: a search "
                        "planner on a busy machine takes over 10 s; a dead or stopped one is noticed within 2 s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--finished-only", action="store_true",
                   help="run nothing: write results.csv and the summary from the grid's episodes finished so far")
    transport.add_arguments(p)


def _jobs(args: argparse.Namespace, names: list[str], zenoh) -> list:
    try:
        scen = sumo_scenarios.select(args.scenarios)
        seeds = parse_seeds(args.seeds)
        for name in names:  # each option typed and checked against every planner of the grid
            planners.parse_options(name, args.planner_kw)
        kw = tuple(sorted(planners.parse_kwargs(args.planner_kw).items()))
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.checkpoint is not None and not Path(args.checkpoint).is_file():
        raise UserError(f"checkpoint {args.checkpoint} not found")
    if args.time_limit is not None and not 0 < args.time_limit <= 3600:
        raise UserError("--time-limit must be in (0, 3600] seconds")
    return [Job(p, s, seed, args.out, args.time_limit, args.checkpoint, kw, zenoh, feedforward=not args.no_feedforward)
            for p in names for s in scen for seed in seeds]


def main(args: argparse.Namespace) -> int:
    names = [p.strip() for p in args.planners.split(",") if p.strip()]
    if not names:
        raise UserError("--planners: give at least one planner name")
    if args.inproc:
        valid = set(planners.names()) | {SUMO_PLANNER}
        bad = [n for n in names if n not in valid]
        if bad:
            raise UserError(f"unknown planner(s) {', '.join(bad)}; valid with --inproc: {', '.join(sorted(valid))}")
    if args.ray_address and args.backend != "ray":
        raise UserError("--ray-address needs --backend ray")
    if args.backend == "ray":
        try:
            import ray  # noqa: F401  (lazy: ray is optional, the ray extra; is it installed?)
        except ImportError:
            raise UserError("--backend ray needs Ray: pip install -e '.[ray]'") from None
    zenoh = None
    if not args.inproc:
        if args.listen:
            raise UserError("eval over Zenoh takes --connect ROUTER or the local default, not --listen")

        transport.check_args(args)
        timeout_s = REMOTE_TIMEOUT_S if args.timeout_s is None else args.timeout_s
        if not 0 < timeout_s <= 3600:
            raise UserError("--timeout-s must be in (0, 3600] seconds")
        zenoh = ZenohLink(args.namespace, tuple(args.connect), timeout_s)
    elif args.timeout_s is not None:
        raise UserError("--timeout-s is for planners over Zenoh (without --inproc)")
    jobs = _jobs(args, names, zenoh)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.finished_only:
        results = [json.loads(j.path.read_text()) for j in jobs if j.path.exists()]
        if not results:
            raise UserError(f"no finished episode of this grid under {args.out}")
        csv_path, md_path = write_results(results, args.out)
        print(f"{len(results)} of {len(jobs)} episodes finished -> {csv_path}, {md_path}")
        return 0
    served = [n for n in names if n != SUMO_PLANNER] if zenoh is not None else []
    with contextlib.ExitStack() as stack:
        if served:
            try:
                started = stack.enter_context(served_planners(served, zenoh, args.checkpoint, jobs[0].planner_kw,
                                                              spawn=not args.no_spawn))
            except (client.PlannerUnavailable, ValueError) as e:
                raise UserError(str(e)) from None
            for n in served:
                print(f"planner {n}: {'started `p2dbm serve`' if n in started else 'alive, used'} "
                      f"(namespace {zenoh.namespace})")
        results = run_grid(jobs, args.workers, progress=not args.no_progress, backend=args.backend,
                           ray_address=args.ray_address)
    csv_path, md_path = write_results(results, args.out)
    print(md_path.read_text())
    print(f"{len(results)} episodes -> {csv_path}, {md_path}")
    return 0
