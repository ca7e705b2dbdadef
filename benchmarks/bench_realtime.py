"""Realtime against lockstep: episodes of `p2dbm run --realtime` beside the lockstep outcome of
the same episode in results/benchmark/<planner>/results.csv (the benchmark's grid).

    python benchmarks/bench_realtime.py [--planner p2dbm] [--episodes onramp_yield:0 ...]
        [--planner-kw rollout_chunk=16 ...] [--out runs/realtime]

Each episode runs in process, on the wall clock (bridge/realtime.py), with the benchmark's
planner options (planners.make) plus --planner-kw; the planner replans as fast as it can
(replan_every=1). Prints one line per episode (both outcomes, answers, misses, plan age) and
the success counts. Realtime results depend on the machine's load: the load average is printed.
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
    ap.add_argument("--out", type=Path, default=None, help="write each episode.json under this folder")
    args = ap.parse_args(argv)
    kw = {"replan_every": 1, **planners.parse_kwargs(args.planner_kw)}
    planner = planners.make(args.planner, **kw)
    lock = lockstep_outcomes(args.planner)
    print(f"{args.planner} realtime, options {kw}, load average {os.getloadavg()[0]:.1f}", flush=True)
    n_rt = n_lock = 0
    for item in args.episodes:
        scen, seed = item.split(":")
        r = run_episode(EpisodeConfig(scen, int(seed), args.planner, realtime=True), planner)
        if args.out:
            write_episode(r, args.out / f"{scen}_s{seed}")
        rt = r.wall.planner_stats["realtime"]
        ls = lock.get((scen, int(seed)), "-")
        n_rt += r.outcome == "success"
        n_lock += ls == "success"
        print(f"  {scen:<22} s{seed}: realtime {r.outcome:<8} lockstep {ls:<8} ({rt['answers']} answers in "
              f"{rt['ticks']} ticks, plan age p50 {rt['plan_age_s_p50']:.1f} s, max {rt['plan_age_s_max']:.1f} s)",
              flush=True)
    print(f"success: realtime {n_rt}/{len(args.episodes)}, lockstep {n_lock}/{len(args.episodes)}; "
          f"load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
