"""The machine's matmul peak by dtype (a lead for issue 8, not a planner figure):

    python benchmarks/bench_matmul_dtypes.py [--threads 1]

A dense 1024 x 1024 matmul in float32, bfloat16 and float16, and one batched matmul of the
decoder's shape (7,680 products of [8, 16] x [16, 72]: 64 rollouts x 30 vehicles x 4 heads,
K = 8 mode queries against 72 memory slots), p50 of 20 (10) calls. On CPUs with AMX
(`lscpu | grep amx_bf16`) oneDNN runs bfloat16 matmuls on the tile units."""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch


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


if __name__ == "__main__":
    main()
