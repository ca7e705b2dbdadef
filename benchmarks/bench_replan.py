"""The p2dbm replan alone (K = 8 ego modes x N = 8 samples, T = 8 steps), on recorded SUMO scenes.

    p2dbm bench planner --preset cpu|paper [--vehicles 30] [--threads 2] [--n 20] [--profile]

Scenes: benchmarks/data/dense_scenes.msgpack (`python benchmarks/record_scenes.py`): with
--vehicles above 20 the `wide` set (onramp_then_drop, observation radius widened, 33-34
vehicles), else the `suite` set (the suite's densest scenes, 18-20 vehicles); each scene cut to
the ego and its --vehicles - 1 nearest. Model: `cpu` the shipped
planner_service/checkpoints/cpu_multimodal.pt; `paper` an untrained model of the paper preset
(D = 128, 4 + 4 layers; the cost does not depend on the weights, but its rollouts collide at
once, so it is timed with prune_collided off: all 64 rollouts for all 7 passes).

Prints, all measured in this process:
  replan p50/p99 (ms) of planner.search(scene) (the planner as it is wired now), and the
    process CPU time of a replan (all threads; on a busy machine closer to the idle wall time)
  model passes: the 7 closed-loop passes over the 64 rollouts, through `model(batch)` (what the
    planner calls) and through `model.rollout_step` (the last layer for the sampled mode only)
  GFLOP of one replan (torch's FLOP counter, matmul-type work; the fused self-attention fast
    path is switched off while counting so that it is seen), achieved GFLOP/s at p50
  peak: a dense 1024 x 1024 float32 matmul on the same threads (the practical peak)
  naive: the same search with `planner_service.model.naive` (the paper's formula pair by pair,
    the static tokens re-projected every pass) and its ratio to the optimised replan
  configurations (VARIANTS, skipped with --no-variants): the exact one, `rollout_chunk` (exact:
    the passes in chunks of 16 rollouts on --threads Python threads, one torch thread per op)
    and `reactive_radius_m`, `reach_margin_m`, `freeze_far` (approximations), every scene once per configuration,
    interleaved so that they share the load: p50, the ratio to the exact one, the share of
    scenes on which the chosen ego mode is the exact one's, and the largest value difference;
    also `exact, seed + 1` (the exact search under the next seed's draws: its agreement with
    itself), `warm_plan` / `warm_modes` (after an untimed replan on the scene 0.1 s earlier) and
    successive halving (`halve_after`), docs/experiments/replan-speed-reuse.md
  --profile: the ops where one replan's time goes (torch.profiler, self CPU time)
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def cut(scene, n: int):
    """The scene with only the ego and its n - 1 nearest vehicles valid."""
    s = dataclasses.replace(scene)
    m = s.vehicles_mask.copy()
    idx = np.flatnonzero(m)
    idx = idx[np.argsort(np.hypot(s.vehicles[idx, 0], s.vehicles[idx, 1]), kind="stable")][:n]
    m[:] = False
    m[idx] = True
    s.vehicles_mask = m
    return s


def scenes_for(vehicles: int) -> list:
    from fixtures.scenes import recorded_scenes

    sets = recorded_scenes()
    pool = sets["suite"] if vehicles <= min(s.num_vehicles for s in sets["suite"]) else sets["wide"]
    if vehicles > min(s.num_vehicles for s in pool):
        from planner_service.errors import UserError

        raise UserError(f"--vehicles {vehicles} exceeds the recorded scenes "
                        f"({min(s.num_vehicles for s in pool)} vehicles); use at most that")
    return [cut(s, vehicles) for s in pool]


def checkpoint_for(preset: str, tmp: Path) -> Path:
    if preset == "cpu":
        from planner_service.planners.p2dbm import DEFAULT_CHECKPOINT

        return DEFAULT_CHECKPOINT
    import torch

    from planner_service.model import checkpoint as ckpt
    from planner_service.model.config import preset as get_preset
    from planner_service.model.network import P2DBM

    p = get_preset("paper")
    torch.manual_seed(0)
    path = tmp / "paper_untrained.pt"
    ckpt.save(path, P2DBM(p.model, p.features), {"note": "untrained, for timing only"})
    return path


def _times(fn, items: list, n: int, cpu: list | None = None) -> np.ndarray:
    """Wall ms of n calls (cycling through items); the process CPU ms of each go to `cpu`."""
    out = []
    for i in range(n):
        c0, t0 = time.process_time(), time.perf_counter()
        fn(items[i % len(items)])
        out.append((time.perf_counter() - t0) * 1e3)
        if cpu is not None:
            cpu.append((time.process_time() - c0) * 1e3)
    return np.asarray(out)


def peak_gflops(reps: int = 20) -> tuple[float, float]:
    """-> GFLOP/s of a dense 1024 x 1024 float32 matmul, by wall time and by process CPU time."""
    import torch

    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    for _ in range(3):
        a @ b
    cpu: list = []
    t = _times(lambda _: a @ b, [None], reps, cpu)
    flop = 2 * 1024 ** 3 / 1e9
    return flop / (np.percentile(t, 50) * 1e-3), flop / (np.percentile(cpu, 50) * 1e-3)


def replan_flops(planner, scene) -> float:
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    fast = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)  # the fused path is invisible to the counter
    try:
        with FlopCounterMode(display=False) as counter:
            planner.reset("flops", 0)
            planner.search(scene)
    finally:
        torch.backends.mha.set_fastpath_enabled(fast)
    return counter.get_total_flops() / 1e9


def model_passes(model, scene, samples: int, steps: int, n: int, threads: int = 1) -> dict:
    """ms of the closed-loop passes of one replan (steps - 1 passes over K * N rollouts, random
    modes), through model(batch), through rollout_step, and through rollout_step in chunks of
    16 rollouts on `threads` Python threads (RolloutSwitches.rollout_chunk)."""
    import torch

    from planner_service.model.features import featurize, to_tensors
    from planner_service.planners.search.config import RolloutSwitches
    from planner_service.planners.search.rollout import rollout_step

    chunked = RolloutSwitches(rollout_chunk=16, rollout_threads=threads)

    with torch.inference_mode():
        f = to_tensors(featurize([scene], model.fc))
        ctx = model.encode_context(f)
        K = model.cfg.modes
        B, A = K * samples, f["veh"].shape[1]
        veh, vmask = f["veh"].expand(B, -1, -1).clone(), f["veh_mask"].expand(B, -1)
        z = torch.randint(0, K, (B, A), generator=torch.Generator().manual_seed(0))
        bi, ai = torch.arange(B)[:, None], torch.arange(A)[None]
        full = lambda _: [model(dict(f, veh=veh, veh_mask=vmask), context=ctx).mean[bi, ai, z, 0]  # noqa: E731
                          for _ in range(steps - 1)]
        step = lambda _: [model.rollout_step(veh, vmask, ctx, z) for _ in range(steps - 1)]  # noqa: E731
        chunk = lambda _: [rollout_step(model, veh, vmask, ctx, z, chunked) for _ in range(steps - 1)]  # noqa: E731
        full(None), step(None), chunk(None)
        return {"forward_ms": float(np.percentile(_times(full, [None], n), 50)),
                "rollout_step_ms": float(np.percentile(_times(step, [None], n), 50)),
                "rollout_step_chunked_ms": float(np.percentile(_times(chunk, [None], n), 50))}


VARIANTS = {
    # name: (P2DBMConfig overrides, exact?)
    "chunked": ({"rollout_chunk": 16}, True),
    "chunked + reactive_radius_m=60": ({"rollout_chunk": 16, "reactive_radius_m": 60.0}, False),
    "chunked + reach_margin_m=10": ({"rollout_chunk": 16, "reach_margin_m": 10.0}, False),
    "chunked + reach_margin_m=10 + freeze_far": ({"rollout_chunk": 16, "reach_margin_m": 10.0, "freeze_far": True}, False),
    # reuse across replans and successive halving (docs/experiments/replan-speed-reuse.md)
    "warm_plan": ({"warm_plan": True}, False),
    "warm_modes": ({"warm_modes": True}, False),
    "halve_after=2 keep=4": ({"halve_after": 2, "halve_keep": 4}, False),
    "halve_after=4 margin=5": ({"halve_after": 4, "halve_margin": 5.0}, False),
    "halve_after=4 keep=4": ({"halve_after": 4, "halve_keep": 4}, False),
    "warm_plan + warm_modes + halve_after=4 keep=4": ({"warm_plan": True, "warm_modes": True, "halve_after": 4,
                                                       "halve_keep": 4}, False),
    "freeze_far + halve_after=4 margin=5": ({"rollout_chunk": 16, "reach_margin_m": 10.0, "freeze_far": True,
                                             "halve_after": 4, "halve_margin": 5.0}, False),
}
NOISE = "exact, seed + 1"
"""The exact search with the next seed's draws of the others' modes: how often the exact search
agrees with itself (the floor an approximation's agreement is read against)."""


def variants(checkpoint: Path, scenes: list, threads: int, samples: int, steps: int, seed: int = 0,
             base: dict | None = None) -> dict:
    """Every scene once per configuration, interleaved (same load): the replan's wall and CPU
    ms, the chosen ego mode against the exact (default) configuration's on the same scene and
    seed, and the largest difference of the candidates' values (over the exact one's candidates).
    A warm_plan / warm_modes configuration first replans on the scene 0.1 s earlier (fixtures.scenes.
    predecessor, constant velocity; untimed), then on the scene with the seed's own draws."""
    import torch

    from fixtures.scenes import predecessor
    from planner_service import planners

    configs = {"exact": {}, NOISE: {}, **{k: {**kw, "rollout_threads": threads} for k, (kw, _) in VARIANTS.items()}}
    made = {k: planners.make("p2dbm", checkpoint=checkpoint, samples=samples, plan_steps=steps, **(base or {}), **kw)
            for k, kw in configs.items()}
    rows: dict = {k: {"wall": [], "cpu": [], "best": [], "diff": []} for k in configs}
    for k, pl in made.items():  # warm-up
        pl.reset("w", seed)
        pl.search(scenes[0])
    for s in scenes:
        ref = None
        for k, pl in made.items():
            pl.reset("v", seed + (k == NOISE))
            if configs[k].get("warm_plan") or configs[k].get("warm_modes"):
                pl.search(predecessor(s))
                pl._gen = torch.Generator().manual_seed(seed)  # this scene's draws as the exact one's
            c0, t0 = time.process_time(), time.perf_counter()
            best, values, _ = pl.search(s)
            r = rows[k]
            r["wall"].append((time.perf_counter() - t0) * 1e3)
            r["cpu"].append((time.process_time() - c0) * 1e3)
            ref = ref or (best, values)
            r["best"].append(best == ref[0])
            r["diff"].append(float(np.abs(values[:len(ref[1])] - ref[1]).max()))
    base = np.median(rows["exact"]["wall"])
    return {k: {"p50_ms": float(np.median(r["wall"])), "p99_ms": float(np.percentile(r["wall"], 99)),
                "cpu_p50_ms": float(np.median(r["cpu"])), "speedup": float(base / np.median(r["wall"])),
                "agreement": float(np.mean(r["best"])), "max_value_diff": max(r["diff"]),
                "exact": k == "exact" or (k != NOISE and VARIANTS[k][1])}
            for k, r in rows.items()}


def profile_table(planner, scene, rows: int = 14) -> str:
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        planner.reset("profile", 0)
        planner.search(scene)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def run(args: argparse.Namespace) -> int:
    from planner_service.planners import set_torch_threads

    set_torch_threads(args.threads)  # before torch loads: idle OpenMP threads sleep (see there)
    import torch

    from planner_service import planners
    from planner_service.errors import UserError
    from planner_service.model.naive import NaiveModel

    if args.vehicles < 1 or args.threads < 1 or args.n < 1 or args.naive_n < 0:
        raise UserError("--vehicles, --threads and --n must be >= 1, --naive-n >= 0")
    torch.set_num_threads(args.threads)
    scenes = scenes_for(args.vehicles)
    samples, steps = 8, 8
    tmp = tempfile.TemporaryDirectory()  # the paper preset's untrained checkpoint lives here until the end
    ckpt_path = checkpoint_for(args.preset, Path(tmp.name))
    # an untrained model's rollouts collide at once and would leave the batch: the paper preset
    # is timed with every rollout kept, the cost a trained model pays when none collides
    keep = {"prune_collided": False} if args.preset == "paper" else {}
    planner = planners.make("p2dbm", checkpoint=ckpt_path, samples=samples, plan_steps=steps, **keep)

    def search(scene) -> None:
        planner.reset("bench", 0)
        planner.search(scene)

    say = (lambda *a: None) if args.json else (lambda line: print(line, flush=True))  # noqa: E731
    load0 = os.getloadavg()[0]
    say(f"p2dbm replan K8 N8 T8, preset {args.preset}, {args.vehicles} vehicles, {len(scenes)} recorded scenes, "
        f"torch threads {args.threads}, load average {load0:.1f}")
    peak, peak_cpu = peak_gflops()
    search(scenes[0])  # warm-up
    cpu: list = []
    t = _times(search, scenes, args.n, cpu)
    out = {"preset": args.preset, "threads": args.threads, "vehicles": args.vehicles, "scenes": len(scenes),
           "n": args.n, "p50_ms": float(np.percentile(t, 50)), "p99_ms": float(np.percentile(t, 99)),
           "cpu_p50_ms": float(np.percentile(cpu, 50)), "peak_gflops": peak, "peak_gflops_cpu": peak_cpu}
    say(f"  replan            p50 {out['p50_ms']:9.1f} ms   p99 {out['p99_ms']:9.1f} ms   (n={args.n}; "
        f"process CPU time p50 {out['cpu_p50_ms']:.0f} ms, all threads)")
    out["gflop"] = replan_flops(planner, scenes[0])
    out["gflops"] = out["gflop"] / (out["p50_ms"] * 1e-3)
    out["gflops_cpu"] = out["gflop"] / (out["cpu_p50_ms"] * 1e-3)
    say(f"  work              {out['gflop']:.2f} GFLOP per replan, {out['gflops']:.1f} GFLOP/s at p50 = "
        f"{100 * out['gflops'] / peak:.1f} % of a dense 1024^2 matmul ({peak:.0f} GFLOP/s)")
    say(f"  by CPU time       {out['gflops_cpu']:.1f} GFLOP/s = {100 * out['gflops_cpu'] / peak_cpu:.1f} % of the "
        f"matmul's {peak_cpu:.0f} GFLOP/s per CPU second")
    out.update(model_passes(planner.model, scenes[0], samples, steps, max(1, args.n // 4), args.threads))
    say(f"  model passes      7 x 64 rollouts: model(batch) {out['forward_ms']:.0f} ms, rollout_step {out['rollout_step_ms']:.0f} ms, "
        f"rollout_step in chunks of 16 on {args.threads} threads {out['rollout_step_chunked_ms']:.0f} ms")
    fast_model = planner.model
    if args.naive_n:
        planner.model = NaiveModel(fast_model)
        cpu_n: list = []
        tn = _times(search, scenes, args.naive_n, cpu_n)
        out["naive_p50_ms"] = float(np.percentile(tn, 50))
        out["naive_cpu_p50_ms"] = float(np.percentile(cpu_n, 50))
        out["naive_ratio"] = out["naive_p50_ms"] / out["p50_ms"]
        out["naive_gflop"] = replan_flops(planner, scenes[0])
        planner.model = fast_model
        say(f"  naive formula     p50 {out['naive_p50_ms']:9.1f} ms   {out['naive_gflop']:.2f} GFLOP   "
            f"(CPU {out['naive_cpu_p50_ms']:.0f} ms): the optimised replan is x{out['naive_ratio']:.2f} faster "
            f"(x{out['naive_cpu_p50_ms'] / out['cpu_p50_ms']:.2f} in CPU time)")
    if args.variants:
        vs = scenes[:args.variant_scenes or len(scenes)]
        out["variants"] = variants(ckpt_path, vs, args.threads, samples, steps, base=keep)
        say(f"  configurations, each of {len(vs)} scenes once, interleaved (seed 0):")
        for k, r in out["variants"].items():
            say(f"    {k:<40} p50 {r['p50_ms']:8.1f} ms p99 {r['p99_ms']:8.1f} (CPU {r['cpu_p50_ms']:.0f})  x{r['speedup']:.2f}  "
                f"{'exact' if r['exact'] else 'approx'}: same ego mode as exact on {100 * r['agreement']:.0f} %, "
                f"values within {r['max_value_diff']:.2g}")
    out["load_avg_1min"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
    say(f"  load average at the end {out['load_avg_1min'][1]:.1f}")
    if args.json:
        print(json.dumps(out, indent=2))
    if args.profile:
        print("where the time of one replan goes, exact (torch.profiler, self CPU time, the first scene):")
        print(profile_table(planner, scenes[0]))
        fastest = list(VARIANTS)[-1]
        print(f"... and with {fastest} (on {args.threads} Python thread(s) of one torch thread each):")
        fast = planners.make("p2dbm", checkpoint=ckpt_path, samples=samples, plan_steps=steps, **keep,
                             **VARIANTS[fastest][0], rollout_threads=args.threads)
        print(profile_table(fast, scenes[0]))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=("cpu", "paper"), default="cpu")
    ap.add_argument("--vehicles", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--naive-n", type=int, default=2)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--no-variants", dest="variants", action="store_false")
    ap.add_argument("--variant-scenes", type=int, default=0, help="the variants on the first N scenes (0 = all)")
    ap.add_argument("--json", action="store_true")
    from planner_service.errors import UserError

    try:
        return run(ap.parse_args(argv))
    except UserError as e:
        print(f"bench_replan: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
