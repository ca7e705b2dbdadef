"""Paced round trips (a tick every GAP_MS, as the bridge does at 10 Hz): RemotePlanner.plan to the
`p2dbm serve` of two trees, alternating call by call. usage: paced.py OLD_ROOT NEW_ROOT N GAP_MS"""
import os, subprocess, sys, time
import numpy as np
old, new, N, gap = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]) / 1e3
sys.path.insert(0, new)
from planner_service import transport
import bridge.client as bc
from tests.synthetic import synthetic_scene
port = transport.free_port(); ns = f"pc{port}"
session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
procs = {name: subprocess.Popen([sys.executable, root + "/benchmarks/bench_transport.py", "--serve", "serve", "--planner", "bench_echo",
                                 "--name", name, "--instance", "x", "--namespace", ns, "--connect", f"tcp/127.0.0.1:{port}", "--workers", "1"],
                                stdin=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=root, env=dict(os.environ, PYTHONPATH=root))
         for name, root in (("old", old), ("new", new))}
disc = bc.Discovery(session, ns)
for n in procs: assert disc.wait_for(n, 30)
rps = {}
for n in procs:
    rps[n] = bc.RemotePlanner(session, disc, n, ns, timeout_s=5.0); rps[n].reset("paced-" + n, 0)
scene = synthetic_scene("bench", seq=1, vehicles=50, road=1000)
T = {n: [] for n in procs}
for i in range(N + 40):
    for n, rp in rps.items():
        time.sleep(gap)
        scene.seq = i + 1; scene.run_id = "paced-" + n
        t = time.perf_counter(); rp.plan(scene); dt = time.perf_counter() - t
        if i >= 40: T[n].append(dt)
for p in procs.values(): p.terminate(); p.wait(5)
disc.close(); session.close()
print(f"paced: one call every {gap*1e3:g} ms, alternating old/new, {N} timed calls each (after 40 warm-up)")
for n, xs in T.items():
    a = np.asarray(xs) * 1e3
    print(f"  {n} ({procs[n].args[1].rsplit('/benchmarks', 1)[0]}): p50 {np.percentile(a,50):.3f} p90 {np.percentile(a,90):.3f} p99 {np.percentile(a,99):.3f} ms")
