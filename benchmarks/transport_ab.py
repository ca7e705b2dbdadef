"""A/B of the planner service's round trip against another source tree, under the same load.

    git worktree add /tmp/old <commit>    (or unpack `git archive <commit>`)
    python benchmarks/transport_ab.py /tmp/old [--rounds 40]

Starts `p2dbm serve --planner bench_echo` from this tree ("new") and from the other tree
("old"), each in its own process connected to this one over tcp loopback, and calls them in
alternating blocks of 50 (a 39.5 KB scene of 50 vehicles and 1,000 road points, a new seq every
call) with this tree's client, so both see the same machine load. Prints p50/p90/p99 in ms;
the first round is warm-up. Numbers, not assertions.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _scene():
    try:
        from tests.synthetic import synthetic_scene
    except ImportError:  # older trees kept it in the wire module
        from planner_service.wire import synthetic_scene
    return synthetic_scene("bench", seq=1, vehicles=50, road=1000)


def main(argv: list[str] | None = None) -> int:
    import numpy as np

    from bridge.client import Discovery, RemotePlanner
    from planner_service import transport

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("other", type=Path, help="the other source tree (its benchmarks/bench_transport.py serves)")
    p.add_argument("--rounds", type=int, default=40, help="blocks of 50 calls per side (default 40)")
    args = p.parse_args(argv)
    trees = {"old": args.other.resolve(), "new": ROOT}
    port = transport.free_port()
    session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
    procs = [subprocess.Popen([sys.executable, str(root / "benchmarks" / "bench_transport.py"), "--serve", "serve",
                               "--planner", "bench_echo", "--namespace", "ab", "--connect", f"tcp/127.0.0.1:{port}",
                               "--workers", "1", "--instance", name], stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=root,
                              env=dict(os.environ, PYTHONPATH=str(root))) for name, root in trees.items()]
    discovery = Discovery(session, "ab")
    try:
        t0 = time.monotonic()
        while len(discovery.instances("bench_echo")) < 2:
            if time.monotonic() - t0 > 60:
                raise SystemExit("the two services did not come up within 60 s")
            time.sleep(0.05)
        scene = _scene()
        planners = {}
        for name in trees:
            rp = RemotePlanner(session, discovery, "bench_echo", "ab", timeout_s=5.0)
            rp._current, rp._used = name, [name]  # pin the instance
            rp.reset(f"bench-{name}", 0)
            planners[name] = rp
        times: dict[str, list[float]] = {name: [] for name in trees}
        seq = 0
        for rnd in range(args.rounds + 1):
            for name, rp in planners.items():
                for _ in range(50):
                    seq += 1
                    scene.seq, scene.run_id = seq, f"bench-{name}"
                    t = time.perf_counter()
                    rp.plan(scene)
                    if rnd > 0:
                        times[name].append(time.perf_counter() - t)
        for name, xs in times.items():
            a = np.asarray(xs) * 1e3
            print(f"{name} ({trees[name]}): n={len(a)} p50 {np.percentile(a, 50):.3f} "
                  f"p90 {np.percentile(a, 90):.3f} p99 {np.percentile(a, 99):.3f} ms")
    finally:
        for proc in procs:
            proc.terminate()
            proc.wait(5)
        discovery.close()
        transport.close_session(session)
    return 0


if __name__ == "__main__":
    sys.exit(main())
