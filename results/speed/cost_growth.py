"""How a replan's cost grows with the vehicles in the scene and the number of rollouts.

    python results/speed/cost_growth.py --out results/speed/2026-12-22_cost_growth [--scenes 2] [--threads 2]

Replan wall ms (p50 over `--scenes` recorded `wide` scenes, 30+ real SUMO vehicles each) of the
search (`p2dbm`, K = 8 learned modes, T 8) at vehicles 10, 30, 60, 100 and K x N = 16, 64, 256
rollouts (N = 2, 8, 32), for the configuration named by --config (default: the fastest one that
agrees with the exact search, docs/experiments/replan-speed-reuse.md) and the exact search in
turn, so that their ratio shares the load. Scenes with more vehicles than were recorded get
copies of the recorded ones at lateral and longitudinal offsets (a denser road, not real
traffic; no copy within 8 m of the ego). The shipped model keeps the ego and its 31 nearest
vehicles (FeatureConfig.max_vehicles = 32): beyond that a scene costs what 32 vehicles cost;
here the cap is raised to 128 so that the model sees every vehicle, which is the growth asked
about. Writes table.md, growth.json and growth.png (log-log, with the fitted exponents) to --out.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

VEHICLES = (10, 30, 60, 100)
SAMPLES = (2, 8, 32)  # x K = 8 modes: 16, 64, 256 rollouts
FASTEST = {"rollout_chunk": 16, "reach_margin_m": 10.0, "freeze_far": True}
OFFSETS_M = ((0.0, 7.0), (0.0, -7.0), (20.0, 3.5), (-20.0, -3.5))


def dense(scene, n: int):
    """The scene with n vehicles (the ego and its n - 1 nearest; copies of the others at
    OFFSETS_M where the recording has fewer)."""
    import bench_replan

    have = int(scene.vehicles_mask.sum())
    if n <= have:
        return bench_replan.cut(scene, n)
    s = dataclasses.replace(scene, vehicles=scene.vehicles.copy(), vehicles_mask=scene.vehicles_mask.copy(),
                            vehicle_ids=scene.vehicle_ids.copy())
    src = np.flatnonzero(scene.vehicles_mask)[1:]
    free = np.flatnonzero(~s.vehicles_mask)
    nid, used = int(scene.vehicle_ids.max()) + 1, 0
    for dx, dy in OFFSETS_M:
        for i in src:
            if have + used >= n:
                return s
            row = scene.vehicles[i].copy()
            c, sn = np.cos(row[2]), np.sin(row[2])
            row[0] += c * dx - sn * dy
            row[1] += sn * dx + c * dy
            if np.hypot(row[0], row[1]) < 8.0:
                continue
            r = free[used]
            s.vehicles[r], s.vehicles_mask[r], s.vehicle_ids[r] = row, True, nid
            nid, used = nid + 1, used + 1
    raise ValueError(f"cannot place {n} vehicles")


def fit(x, y) -> float:
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--config", default=json.dumps(FASTEST), help="JSON of P2DBMConfig flat keys")
    args = ap.parse_args(argv)
    from planner_service.planners import set_torch_threads

    set_torch_threads(args.threads)
    import torch

    from fixtures.scenes import recorded_scenes
    from planner_service import planners

    torch.set_num_threads(args.threads)
    cfg = json.loads(args.config)
    base = recorded_scenes()["wide"][:args.scenes]
    made = {}
    for label, kw in (("fast", {**cfg, "rollout_threads": args.threads} if cfg.get("rollout_chunk") else cfg),
                      ("exact", {})):
        for n in SAMPLES:
            p = planners.make("p2dbm", samples=n, plan_steps=8, **kw)
            p.model.fc = dataclasses.replace(p.model.fc, max_vehicles=128)  # the model sees every vehicle
            made[label, n] = p
            p.reset("warm-up", 0)  # the first call pays one-time costs (weight caches, the thread pool)
            p.search(base[0])
    rows = []
    for v in VEHICLES:
        scenes = [dense(s, v) for s in base]
        for n in SAMPLES:
            ms: dict = {"fast": [], "exact": []}
            for s in scenes:
                for label in ms:
                    p = made[label, n]
                    p.reset("growth", 0)
                    t0 = time.perf_counter()
                    p.search(s)
                    ms[label].append((time.perf_counter() - t0) * 1e3)
            row = {"vehicles": v, "rollouts": 8 * n, "fast_ms": float(np.median(ms["fast"])),
                   "exact_ms": float(np.median(ms["exact"]))}
            rows.append(row)
            print(f"  {v:4d} vehicles {8 * n:4d} rollouts: fast {row['fast_ms']:8.0f} ms, "
                  f"exact {row['exact_ms']:8.0f} ms, "
                  f"x{row['exact_ms'] / row['fast_ms']:.2f}", flush=True)
    exps = {"vs_vehicles": {}, "vs_rollouts": {}}
    for label in ("fast", "exact"):
        exps["vs_vehicles"][label] = {r: fit(VEHICLES, [x[f"{label}_ms"] for x in rows if x["rollouts"] == r])
                                      for r in (8 * n for n in SAMPLES)}
        exps["vs_rollouts"][label] = {v: fit([8 * n for n in SAMPLES],
                                             [x[f"{label}_ms"] for x in rows if x["vehicles"] == v])
                                      for v in VEHICLES}
    args.out.mkdir(parents=True, exist_ok=True)
    cmd = "python results/speed/cost_growth.py " + " ".join(argv if argv is not None else sys.argv[1:])
    (args.out / "growth.json").write_text(json.dumps({"command": cmd, "config": cfg, "rows": rows, "exponents": exps},
                                                     indent=2))
    lines = [f"`{cmd}`; configuration {cfg} against the exact search, in turn; wall ms p50 over {len(base)} scenes",
             "", "| vehicles | rollouts | fast ms | exact ms | exact / fast |", "|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['vehicles']} | {r['rollouts']} | {r['fast_ms']:.0f} | {r['exact_ms']:.0f} | "
              f"{r['exact_ms'] / r['fast_ms']:.2f} |" for r in rows]
    lines += ["", "fitted exponents (log ms against log vehicles, per rollouts; against log rollouts, per vehicles):"]
    for what, d in exps.items():
        for label, e in d.items():
            lines.append(f"- {what} {label}: " + ", ".join(f"{k}: {x:.2f}" for k, x in e.items()))
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    plot(rows, exps, args.out / "growth.png")
    print("\n".join(lines))
    return 0


def plot(rows: list, exps: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for n in SAMPLES:
        r = 8 * n
        for label, style in (("fast", "-o"), ("exact", "--x")):
            a.loglog(VEHICLES, [x[f"{label}_ms"] for x in rows if x["rollouts"] == r], style,
                     label=f"{label}, {r} rollouts (slope {exps['vs_vehicles'][label][r]:.2f})")
    for v in VEHICLES:
        b.loglog([8 * n for n in SAMPLES], [x["fast_ms"] for x in rows if x["vehicles"] == v], "-o",
                 label=f"fast, {v} vehicles (slope {exps['vs_rollouts']['fast'][v]:.2f})")
    a.set(xlabel="vehicles in the scene", ylabel="replan ms (p50)")
    b.set(xlabel="rollouts (K x N)", ylabel="replan ms (p50)")
    a.legend(fontsize=7)
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
