"""Alternating blocks over (server, client-wait mode). usage: ab2.py ROOT ROUNDS BLOCK SPIN_US server:mode ..."""
import json, os, subprocess, sys, time
import numpy as np
ROOT = sys.argv[1]; sys.path.insert(0, ROOT)
rounds, block, spin_us = int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
combos = [c.split(":") for c in sys.argv[5:]]
import zenoh
from planner_service import transport, wire
import bridge.client as bc
from tests.synthetic import synthetic_scene
port = transport.free_port(); ns = f"st{port}"
session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
servers = sorted({s for s, _ in combos})
PFX = ['taskset', '-c', os.environ['SRV_CPU']] if os.environ.get('SRV_CPU') else []
def spawn(m):
    if m == "serve":
        return subprocess.Popen(PFX + [sys.executable, ROOT + "/benchmarks/bench_transport.py", "--serve", "serve", "--planner", "bench_echo",
                                 "--name", "serve", "--instance", "x", "--namespace", ns, "--connect", f"tcp/127.0.0.1:{port}", "--workers", "1"],
                                stdin=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=dict(os.environ, PYTHONPATH=ROOT))
    return subprocess.Popen(PFX + [sys.executable, "/tmp/s10/stamp_srv.py", m, str(port), f"/tmp/s10/ab_{m}.json"], stdin=subprocess.PIPE,
                            env=dict(os.environ, PYTHONPATH=ROOT), stderr=subprocess.DEVNULL)
procs = {m: spawn(m) for m in servers}
disc = bc.Discovery(session, ns)
for m in servers:
    assert disc.wait_for(m, 30), m
scene = synthetic_scene("bench", seq=1, vehicles=50, road=1000)
ZError = zenoh.ZError
SPIN = spin_us / 1e6
pc = time.perf_counter
def first_block(replies):
    for r in replies:
        return r
def first_spin(replies):
    end = pc() + SPIN
    try:
        while pc() < end:
            r = replies.try_recv()
            if r is not None:
                return r
    except ZError:
        return None
    for r in replies:
        return r
WAIT = {"block": first_block, "spin": first_spin}
def caller(m, mode):
    if mode == "rp":
        rp = bc.RemotePlanner(session, disc, m, ns, timeout_s=5.0); rp.reset("r" + m, 0)
        return rp.plan
    key = wire.plan_key(ns, m, "x"); wait = WAIT[mode]
    def plan(scene):
        payload = wire.encode_scene(scene)
        r = wait(session.get(key, payload=payload, encoding=wire.SCENE_ENCODING, timeout=5.0, express=True,
                             consolidation=zenoh.ConsolidationMode.NONE, priority=zenoh.Priority.INTERACTIVE_HIGH))
        t = wire.decode_target(r.ok.payload.to_bytes())
    return plan
calls = {(s, m): caller(s, m) for s, m in combos}
T = {k: [] for k in calls}
flt = lambda pid: int(open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()[7])
F0 = {m: flt(p.pid) for m, p in procs.items()}
seq = 0
for rnd in range(rounds + 1):
    for k, f in calls.items():
        for i in range(block):
            seq += 1; scene.seq = seq; scene.run_id = "r" + k[0]
            t0 = pc(); f(scene); dt = pc() - t0
            if rnd > 0 and i > 0:   # the first call of a block pays the switch between servers
                T[k].append(dt)
F1 = {m: flt(p.pid) for m, p in procs.items()}
for p in procs.values():
    p.terminate() if p.stdin is None else p.stdin.close(); p.wait(10)
disc.close(); session.close()
print(f"p50 / p90 / p99 / mean ms, {rounds} rounds x {block - 1} timed calls per combo (spin budget {spin_us:g} us)")
for k, xs in T.items():
    a = np.asarray(xs) * 1e3
    nk = sum(block * (rounds + 1) for kk in T if kk[0] == k[0])
    print(f"  {k[0]:>10}:{k[1]:<6} {np.percentile(a,50):6.3f} / {np.percentile(a,90):6.3f} / {np.percentile(a,99):6.3f} / {a.mean():6.3f}   server minor faults/call {(F1[k[0]] - F0[k[0]]) / nk:.2f}")
