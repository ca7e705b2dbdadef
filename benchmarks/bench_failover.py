"""Failure-detection benchmark: how fast the bridge notices a dead or hung planner, and how
fast a planner service stops. The tests check that each of these happens and by which
mechanism, never how fast (a loaded CI machine must not fail them); the figures the README
promises come from here.

    python benchmarks/bench_failover.py [--n 5]

Each trial starts a real `p2dbm serve` (the test `echo` planner) in another process, connected
to this process's Zenoh session on tcp loopback, and measures
  killed    SIGKILL of the service between two ticks -> PlannerUnavailable (lost liveliness token;
            RemotePlanner timeout 10 s, so only the token can end it that fast)
  hung      the service stops answering -> PlannerUnavailable("unresponsive"), timeout 0.5 s
  sigterm   SIGTERM -> the service process has exited (clean shutdown)
Prints p50/p99 (seconds) over the trials. Numbers depend on the machine's load; rerun to compare.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fixtures.scenes import synthetic_scene  # noqa: E402
from fixtures.services import open_hub, serve, stop  # noqa: E402


class _WarmupFailed(RuntimeError):
    pass


def _trials(kind: str, n: int) -> np.ndarray:
    """n measurements; a trial whose warm-up request failed is retried (at most 2n extra)."""
    out: list[float] = []
    for _ in range(3 * n):
        try:
            out.append(_trial(kind))
        except _WarmupFailed as e:
            print(f"{kind}: warm-up failed, trial repeated ({e})", file=sys.stderr)
        if len(out) == n:
            break
    if not out:
        raise SystemExit(f"bench_failover: no {kind} trial got past its warm-up")
    return np.array(out)


def _trial(kind: str) -> float:
    from bridge.client import Discovery, PlannerUnavailable, RemotePlanner
    from planner_service import transport

    port = transport.free_port()
    ns = f"b{port}"
    session = open_hub(port)
    discovery = Discovery(session, ns)
    env = {"ECHO_DELAY_S": "0.05"} if kind != "hung" else {"ECHO_HANG_AFTER": "1"}
    try:
        with serve(port, ns, env=env) as proc:
            if not discovery.wait_for("echo", 60.0):
                raise RuntimeError("the echo planner never came up")
            if kind == "sigterm":
                return stop(proc, signal.SIGTERM, timeout_s=30.0)
            p = RemotePlanner(session, discovery, "echo", ns, timeout_s=10.0 if kind == "killed" else 0.5,
                              first_timeout_s=30.0)  # the run's first target may wait for a loaded machine
            p.reset("bench", 0)
            try:
                p.plan(synthetic_scene("bench", seq=0, vehicles=10, road=100))
            except PlannerUnavailable as e:  # the warm-up failed (an overloaded machine): not a measurement
                raise _WarmupFailed(str(e)) from None
            if kind == "killed":
                proc.kill()
            t0 = time.monotonic()
            try:
                for seq in range(1, 10_000):
                    p.plan(synthetic_scene("bench", seq=seq, vehicles=10, road=100))
                raise RuntimeError(f"{kind}: the planner kept answering")
            except PlannerUnavailable:
                return time.monotonic() - t0
            finally:
                p.close()
    finally:
        discovery.close()
        session.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_failover", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5, help="trials per measurement (default 5)")
    args = ap.parse_args(argv)
    if args.n < 1:
        print("bench_failover: --n must be >= 1", file=sys.stderr)
        return 2
    for kind in ("killed", "hung", "sigterm"):
        xs = _trials(kind, args.n)
        print(f"{kind:8s} n={len(xs)}  p50 {np.percentile(xs, 50):.3f} s  p99 {np.percentile(xs, 99):.3f} s  "
              f"max {xs.max():.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
