"""Planner benchmark: the compute of one answer per planner, on real scenes, in one process.

    p2dbm bench planner [--n 20]        (or: python benchmarks/bench_planner.py)
    p2dbm bench planner --preset cpu|paper [--vehicles 30] [--threads 2] [--n 20]

With --preset: the p2dbm replan (K8 N8 T8) alone, see `bench_replan.py` beside this file.

Scenes: every 20th tick of an autopilot episode of `onramp_yield` seed 0 (real SUMO traffic).
Prints p50/p99 (ms) of planner.plan(scene) for a fresh replan each call:
  autopilot                 the rule-based expert (the baseline of the ratios)
  il                        one forward pass of the multimodal model (imitation)
  open_loop                 one forward pass, K x N rollouts replayed without reaction
  p2dbm N=4 / N=8           closed loop: 8 batched passes over K x N rollouts
torch runs on `--threads` threads. Numbers depend on the machine's load; rerun to compare.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


class _Grab:
    def __init__(self, every: int) -> None:
        self.every, self.scenes = every, []

    def on_scene(self, scene) -> None:
        if scene.seq % self.every == 0 and scene.seq > 0:
            self.scenes.append(scene)


def _scenes(every: int = 20):
    from bridge.episode import EpisodeConfig, run_episode
    from planner_service import planners

    grab = _Grab(every)
    run_episode(EpisodeConfig("onramp_yield", 0, "autopilot", time_limit_s=30.0), planners.make("autopilot"), [grab])
    return grab.scenes


def _time(planner, scenes, n: int) -> np.ndarray:
    out = []
    for i in range(n):
        planner.reset(f"bench{i}", 0)  # a fresh replan (no held plan)
        s = scenes[i % len(scenes)]
        t0 = time.perf_counter()
        planner.plan(s)
        out.append((time.perf_counter() - t0) * 1e3)
    return np.asarray(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20, help="timed answers per planner")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--preset", choices=("cpu", "paper"), default=None,
                    help="benchmark the p2dbm replan alone with this model preset (see bench_replan.py)")
    ap.add_argument("--vehicles", type=int, default=30, help="with --preset: vehicles per scene")
    ap.add_argument("--naive-n", type=int, default=2, help="with --preset: timed replans of the naive formulation")
    ap.add_argument("--profile", action="store_true", help="with --preset: print where the time of one replan goes")
    ap.add_argument("--no-variants", dest="variants", action="store_false",
                    help="with --preset: skip the faster configurations (bench_replan.VARIANTS) and their agreement")
    ap.add_argument("--variant-scenes", type=int, default=0,
                    help="with --preset: run the configurations on the first N recorded scenes only (0 = all 8)")
    args = ap.parse_args(argv)
    from planner_service.planners import set_torch_threads

    set_torch_threads(args.threads)  # before torch loads: idle OpenMP threads sleep (see there)
    if args.preset:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import bench_replan

        return bench_replan.run(args)
    import torch

    from planner_service import planners

    torch.set_num_threads(args.threads)
    scenes = _scenes()
    nveh = [s.num_vehicles for s in scenes]
    cases = [("autopilot", {}), ("il", {}), ("open_loop", {}), ("p2dbm N=4", {"samples": 4}), ("p2dbm N=8", {"samples": 8})]
    rows = {}
    for label, kw in cases:
        name = label.split()[0]
        n = args.n if name != "autopilot" else max(args.n, 200)
        p = planners.make(name, **kw)
        _time(p, scenes, 2)  # warm-up
        t = _time(p, scenes, n)
        rows[label] = {"p50_ms": float(np.percentile(t, 50)), "p99_ms": float(np.percentile(t, 99)), "n": n}
    base = rows["autopilot"]["p50_ms"]
    if args.json:
        print(json.dumps({"threads": args.threads, "scenes": len(scenes), "vehicles": nveh, "rows": rows}, indent=2))
        return 0
    print(f"{len(scenes)} scenes of onramp_yield seed 0, {min(nveh)}-{max(nveh)} vehicles; torch threads {args.threads}")
    for label, r in rows.items():
        print(f"  {label:<12} p50 {r['p50_ms']:9.2f} ms   p99 {r['p99_ms']:9.2f} ms   x{r['p50_ms'] / base:8.1f} autopilot (n={r['n']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
