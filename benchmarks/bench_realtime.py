"""Realtime against lockstep: episodes of `p2dbm run --realtime` beside the lockstep outcome of
the same episodes.

    python benchmarks/bench_realtime.py [--planner p2dbm] [--episodes onramp_yield:0 ...]
        [--planner-kw rollout_chunk=16 ...] [--latency-ticks D] [--lockstep] [--time-indexed]
        [--out runs/realtime]

Each episode runs in process, on the wall clock (bridge/realtime.py), with the benchmark's
planner options (planners.make) plus --planner-kw; the planner replans as fast as it can
(replan_every=1). `--latency-ticks D` runs the deterministic emulation instead (lockstep, the
answer to tick t's scene first applied at tick t + D; EpisodeConfig.latency_ticks): no wall
clock, reproducible, any load. The lockstep outcome is the grid's (results/benchmark/<planner>/
results.csv) or, with `--lockstep`, the same episode run here in lockstep with the benchmark's
planner options (its own replan_every), so both columns come from the same code.
`--time-indexed` holds stale plans the old way (bridge/realtime.py HOLD_FROM_PROGRESS). Prints one
line per episode (both outcomes, answers, plan age) and the success and offroad counts.
Realtime results depend on the machine's load: the load average is printed.
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DEFAULT = ("onramp_yield:0", "onramp_then_drop:0", "onramp_short:0", "driveway_exit:0", "onramp_yield:1",
           "roundabout_entry:0")


def lockstep_outcomes(planner: str) -> dict:
    path = ROOT / "results" / "benchmark" / planner / "results.csv"
    if not path.is_file():
        return {}
    with path.open() as f:
        return {(r["scenario"], int(r["seed"])): r["outcome"] for r in csv.DictReader(f)}


def main(argv: list[str] | None = None) -> int:
    from bridge.episode import EpisodeConfig, run_episode, write_episode
    from planner_service import planners

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planner", default="p2dbm")
    ap.add_argument("--episodes", nargs="*", default=list(DEFAULT), metavar="SCENARIO:SEED")
    ap.add_argument("--planner-kw", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--latency-ticks", type=int, default=0, metavar="D",
                    help="emulate a planner latency of D ticks in lockstep instead of the wall clock")
    ap.add_argument("--lockstep", action="store_true",
                    help="run the lockstep column here (benchmark options) instead of reading the grid's results")
    ap.add_argument("--lockstep-only", action="store_true",
                    help="only the lockstep column (deterministic: needs no quiet machine)")
    ap.add_argument("--time-indexed", action="store_true",
                    help="hold stale plans by the time elapsed (the old held_target), for comparison")
    ap.add_argument("--out", type=Path, default=None, help="write each episode.json under this folder")
    args = ap.parse_args(argv)
    if args.time_indexed:
        from bridge import realtime  # noqa: PLC0415

        realtime.HOLD_FROM_PROGRESS = False
    user_kw = planners.parse_kwargs(args.planner_kw)
    kw = {"replan_every": 1, **user_kw}
    try:
        planner = planners.make(args.planner, **kw)
    except ValueError as e:  # a planner without a hold of its own (autopilot, pdm) replans every call anyway
        if "replan_every" not in str(e) or "replan_every" in user_kw:
            raise
        kw = dict(user_kw)
        planner = planners.make(args.planner, **kw)
    args.lockstep |= args.lockstep_only
    lock_planner = planners.make(args.planner, **user_kw) if args.lockstep else None
    lock = {} if args.lockstep else lockstep_outcomes(args.planner)
    mode = f"latency {args.latency_ticks} ticks (emulated)" if args.latency_ticks else "realtime"
    mode += ", held plans time-indexed (old)" if args.time_indexed else ""
    print(f"{args.planner} {mode}, options {kw}, load average {os.getloadavg()[0]:.1f}", flush=True)
    n_rt = n_lock = off_rt = off_lock = 0
    for item in args.episodes:
        scen, seed = item.split(":")
        cfg = EpisodeConfig(scen, int(seed), args.planner, realtime=not args.latency_ticks,
                            latency_ticks=args.latency_ticks)
        if args.lockstep_only:
            lr = run_episode(EpisodeConfig(scen, int(seed), args.planner), lock_planner)
            n_lock += lr.outcome == "success"
            off_lock += lr.outcome == "offroad"
            print(f"  {scen:<22} s{seed}: lockstep {lr.outcome:<8} {lr.detail}", flush=True)
            continue
        r = run_episode(cfg, planner)
        if args.out:
            write_episode(r, args.out / f"{scen}_s{seed}")
        if lock_planner is not None:
            lr = run_episode(EpisodeConfig(scen, int(seed), args.planner), lock_planner)
            ls = lr.outcome
            if args.out:
                write_episode(lr, args.out / "lockstep" / f"{scen}_s{seed}")
        else:
            ls = lock.get((scen, int(seed)), "-")
        rt = r.wall.planner_stats["latency" if args.latency_ticks else "realtime"]
        n_rt += r.outcome == "success"
        n_lock += ls == "success"
        off_rt += r.outcome == "offroad"
        off_lock += ls == "offroad"
        print(f"  {scen:<22} s{seed}: {'latency' if args.latency_ticks else 'realtime'} {r.outcome:<8} "
              f"lockstep {ls:<8} ({rt['answers']} answers in {rt['ticks']} ticks, plan age p50 "
              f"{rt['plan_age_s_p50']:.1f} s, max {rt['plan_age_s_max']:.1f} s; load {os.getloadavg()[0]:.1f})",
              flush=True)
    n = len(args.episodes)
    if args.lockstep_only:
        print(f"success: lockstep {n_lock}/{n}; offroad {off_lock}/{n}; load average {os.getloadavg()[0]:.1f}")
        return 0
    print(f"success: {'latency' if args.latency_ticks else 'realtime'} {n_rt}/{n}, lockstep {n_lock}/{n}; "
          f"offroad {off_rt}/{n} vs {off_lock}/{n}; load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
