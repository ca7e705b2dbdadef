"""p2dbm_route's replan with and without planner options, on recorded SUMO scenes, in one process.

    python benchmarks/bench_route_options.py follow_accels_mps2=1.5,3 [--reps 2] [--threads 1]

Scenes: benchmarks/data/dense_scenes.msgpack (both sets, `python benchmarks/record_scenes.py`).
Every scene is planned by the planner as registered and by the same planner with the options
(KEY=VALUE, as `--planner-kw`), alternating scene by scene so that both share the machine's
load, each replan fresh (replan_every=1). Prints p50/p99 (ms) of planner.plan(scene) for both,
their mean candidate counts, the ratio of mean times and the share of scenes on which both
choose a plan that ends within 0.5 m of the other's (the same choice where the options only add
candidates that lose). Numbers depend on the machine's load; compare within one run.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("options", nargs="+", metavar="KEY=VALUE")
    ap.add_argument("--planner", default="p2dbm_route")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    from fixtures.scenes import recorded_scenes
    from planner_service.planners import make, parse_kwargs, set_torch_threads

    set_torch_threads(args.threads)
    kw = parse_kwargs(args.options)
    scenes = [s for v in recorded_scenes().values() for s in v]
    base, new = make(args.planner, replan_every=1), make(args.planner, replan_every=1, **kw)
    times: dict[str, list[float]] = {"registered": [], "with options": []}
    counts: dict[str, list[int]] = {"registered": [], "with options": []}
    same = []
    for _ in range(args.reps):
        for s in scenes:
            ends = []
            for name, p in (("registered", base), ("with options", new)):
                t0 = time.perf_counter()
                p.plan(s)
                times[name].append((time.perf_counter() - t0) * 1e3)
                tr = p.last_search
                counts[name].append(len(tr.values))
                ends.append(tr.plans[tr.best][-1, :2])
            same.append(float(np.hypot(*(ends[0] - ends[1]))) < 0.5)
    print(f"{len(scenes)} scenes x {args.reps}, {args.planner}, options {kw}, {args.threads} torch thread(s)")
    for name in times:
        t = np.asarray(times[name])
        print(f"  {name:13s} p50 {np.percentile(t, 50):7.1f} ms  p99 {np.percentile(t, 99):7.1f} ms  "
              f"candidates {np.mean(counts[name]):.1f}")
    print(f"  ratio of mean times {np.mean(times['with options']) / np.mean(times['registered']):.2f}; "
          f"same choice (ends within 0.5 m) on {np.mean(same) * 100:.0f} % of replans")
    return 0


if __name__ == "__main__":
    sys.exit(main())
