"""The machine's matmul peak by dtype (a lead for issue 8, not a planner figure):

    python benchmarks/bench_matmul_dtypes.py [--threads 1] [--model]

A dense 1024 x 1024 matmul in float32, bfloat16 and float16, and one batched matmul of the
decoder's shape (7,680 products of [8, 16] x [16, 72]: 64 rollouts x 30 vehicles x 4 heads,
K = 8 mode queries against 72 memory slots), p50 of 20 (10) calls. On CPUs with AMX
(`lscpu | grep amx_bf16`) oneDNN runs bfloat16 matmuls on the tile units.

--model: the shipped checkpoint as a whole cast to bfloat16 (weights, features, context),
one closed-loop pass (`P2DBM.rollout_step`) of 64 rollouts of a recorded 30-vehicle scene,
p50 of 5 against float32 in the same process, and how far the bfloat16 steps land from the
float32 ones (metres)."""
from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def p50_ms(fn, n: int) -> float:
    for _ in range(3):
        fn()
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        t.append((time.perf_counter() - t0) * 1e3)
    return float(np.percentile(t, 50))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--model", action="store_true", help="also one rollout_step of the shipped model in bfloat16")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s)")
    for dt in (torch.float32, torch.bfloat16, torch.float16):
        a, b = torch.randn(1024, 1024, dtype=dt), torch.randn(1024, 1024, dtype=dt)
        ms = p50_ms(lambda: a @ b, 20)
        print(f"  dense 1024^2  {str(dt):15s} {ms:7.2f} ms  {2 * 1024 ** 3 / ms / 1e6:6.0f} GFLOP/s")
    for dt in (torch.float32, torch.bfloat16):
        q, k = torch.randn(7680, 8, 16, dtype=dt), torch.randn(7680, 16, 72, dtype=dt)
        ms = p50_ms(lambda: torch.bmm(q, k), 10)
        print(f"  bmm decoder   {str(dt):15s} {ms:7.2f} ms  {2 * q.numel() * 72 / ms / 1e6:6.1f} GFLOP/s")
    if args.model:
        model_pass()


def _cast(x, dt):
    if isinstance(x, torch.Tensor) and x.is_floating_point():
        return x.to(dt)
    return {k: _cast(v, dt) for k, v in x.items()} if isinstance(x, dict) else x


def model_pass(vehicles: int = 30, rollouts: int = 64) -> None:
    sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]
    import bench_replan

    from planner_service.model.features import featurize, to_tensors
    from planner_service.planners.learned import load_model
    from planner_service.planners.p2dbm import DEFAULT_CHECKPOINT

    model = load_model(DEFAULT_CHECKPOINT).model
    scene = bench_replan.scenes_for(vehicles)[0]
    out, ms = {}, {}
    with torch.inference_mode():
        f = to_tensors(featurize([scene], model.fc))
        K, A = model.cfg.modes, f["veh"].shape[1]
        z = torch.randint(0, K, (rollouts, A), generator=torch.Generator().manual_seed(0))
        for dt in (torch.float32, torch.bfloat16):
            m, fd = copy.deepcopy(model).to(dt), _cast(f, dt)
            ctx = m.encode_context(fd)
            veh, vmask = fd["veh"].expand(rollouts, -1, -1).clone(), fd["veh_mask"].expand(rollouts, -1)
            out[dt] = m.rollout_step(veh, vmask, ctx, z).float()
            ms[dt] = p50_ms(lambda: m.rollout_step(veh, vmask, ctx, z), 5)
            print(f"  rollout_step  {str(dt):15s} {ms[dt]:7.1f} ms  ({rollouts} rollouts, {vehicles} vehicles)")
    d = (out[torch.float32] - out[torch.bfloat16])[..., :2].norm(dim=-1) * model.fc.scale_m
    print(f"  bfloat16 / float32: x{ms[torch.float32] / ms[torch.bfloat16]:.2f}; its steps land "
          f"{d.mean():.3f} m (mean), {d.max():.3f} m (max) from float32's")


if __name__ == "__main__":
    main()
