"""Cheaper arithmetic for the model's linear layers on this CPU, measured (a lead, not a switch):

    python benchmarks/bench_arith.py [--threads 2] [--reps 5]

1. One linear layer of the decoder's feed-forward shape (64 rollouts x 30 vehicles x K = 8
   modes = 15,360 rows, 64 -> 256 and 256 -> 64) in float32, bfloat16 (torch's CPU kernels)
   and int8 (torch's dynamic quantization: int8 weights, activations quantized per call,
   the `x86` engine: fbgemm with AVX2), p50 ms, interleaved.
2. One closed-loop pass (`P2DBM.rollout_step`, 64 rollouts of a recorded 30-vehicle scene) of
   the shipped model in float32, cast whole to bfloat16, and with its `nn.Linear` modules
   (feed-forwards, embeddings, the self-attention's feed-forward, the heads; not the folded
   attention weights, which are plain tensors) dynamically quantized to int8: p50 ms, its
   ratio to float32 and how far its steps land from float32's (metres).
Each figure is a ratio against float32 measured in the same process, in turns.
"""
from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]


def interleaved(fns: dict, reps: int) -> dict:
    """p50 ms of every fn, called in turns (they share the load)."""
    for fn in fns.values():
        fn()
    t: dict = {k: [] for k in fns}
    for _ in range(reps):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            t[k].append((time.perf_counter() - t0) * 1e3)
    return {k: float(np.percentile(v, 50)) for k, v in t.items()}


def linear_layers(reps: int) -> None:
    from torch.ao.nn.quantized.dynamic import Linear as QLinear

    rows = 64 * 30 * 8
    for i, o in ((64, 256), (256, 64)):
        lin = nn.Linear(i, o).eval()
        x = torch.randn(rows, i)
        lb, xb = copy.deepcopy(lin).to(torch.bfloat16), x.to(torch.bfloat16)
        q = QLinear.from_float(_with_qconfig(lin))
        with torch.inference_mode():
            ms = interleaved({"float32": lambda: lin(x), "bfloat16": lambda: lb(xb), "int8": lambda: q(x)}, reps * 4)
            err = (q(x) - lin(x)).abs().max() / lin(x).abs().max()
        each = ", ".join(f"{k} {v:.2f} ms (x{ms['float32'] / v:.2f})" for k, v in ms.items())
        print(f"  linear [{rows}, {i}] -> {o}: {each}"
              + f"; int8 max error {100 * float(err):.2f} % of the largest output")


def _with_qconfig(lin: nn.Linear) -> nn.Linear:
    m = copy.deepcopy(lin)
    m.qconfig = torch.ao.quantization.default_dynamic_qconfig
    return m


def QUANTIZABLE(model: nn.Module) -> list[str]:
    """The nn.Linear modules that the model calls as modules: the embeddings and the
    feed-forwards (the attention's weights are folded into plain tensors, the heads' rows are
    read as tensors, and the decoder self-attention layers' fused path reads their weights)."""
    names = [n for n, m in model.named_modules() if isinstance(m, nn.Linear)]
    return [n for n in names if n.startswith(("embed.", "enc_ff."))]


def model_pass(reps: int, vehicles: int = 30, rollouts: int = 64) -> None:
    sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]
    import bench_replan

    from planner_service.model.features import featurize, to_tensors
    from planner_service.planners.learned import load_model
    from planner_service.planners.p2dbm import DEFAULT_CHECKPOINT

    model = load_model(DEFAULT_CHECKPOINT).model.eval()
    scene = bench_replan.scenes_for(vehicles)[0]
    f = to_tensors(featurize([scene], model.fc))
    K, A = model.cfg.modes, f["veh"].shape[1]
    z = torch.randint(0, K, (rollouts, A), generator=torch.Generator().manual_seed(0))
    bf = copy.deepcopy(model).to(torch.bfloat16)  # cast outside inference mode (cached weights keep versions)
    i8 = torch.ao.quantization.quantize_dynamic(copy.deepcopy(model), set(QUANTIZABLE(model)), dtype=torch.qint8)
    n_q = sum(type(m).__module__.startswith("torch.ao.nn.quantized") for m in i8.modules())
    fb = {k: (v.to(torch.bfloat16) if v.is_floating_point() else v) for k, v in f.items()}
    runs = {}
    with torch.inference_mode():
        for name, m, fd in (("float32", model, f), ("bfloat16", bf, fb), ("int8 linears", i8, f)):
            try:
                ctx = m.encode_context(fd)
                veh, vmask = fd["veh"].expand(rollouts, -1, -1).clone(), fd["veh_mask"].expand(rollouts, -1)
                m.rollout_step(veh, vmask, ctx, z)
                runs[name] = (lambda m=m, veh=veh, vmask=vmask, ctx=ctx: m.rollout_step(veh, vmask, ctx, z))
            except Exception as e:  # noqa: BLE001  (a dtype the model's code does not run in: say so)
                print(f"  rollout_step {name}: does not run ({type(e).__name__}: {str(e).splitlines()[0][:120]})")
        ms = interleaved(runs, reps)
        ref = runs["float32"]()
        for name, fn in runs.items():
            d = (fn().float() - ref)[..., :2].norm(dim=-1) * model.fc.scale_m
            print(f"  rollout_step {name:<13} {ms[name]:8.1f} ms  x{ms['float32'] / ms[name]:.2f} float32's speed; "
                  f"steps {float(d.mean()):.4f} m mean, {float(d.max()):.4f} m max from float32's")
    print(f"  ({rollouts} rollouts, {vehicles} vehicles; int8: {n_q} nn.Linear modules quantized)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), quantized engine {torch.backends.quantized.engine}")
    linear_layers(args.reps)
    model_pass(args.reps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
