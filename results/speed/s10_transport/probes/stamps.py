"""Cross-process stamps: one client, servers MODES..., alternating blocks. usage: stamps.py ROOT ROUNDS BLOCK MODE..."""
import json, os, subprocess, sys, time
import numpy as np
ROOT = sys.argv[1]; sys.path.insert(0, ROOT)
rounds, block, modes = int(sys.argv[2]), int(sys.argv[3]), sys.argv[4:]
import zenoh
from planner_service import transport, wire
import bridge.client as bc
from tests.synthetic import synthetic_scene
port = transport.free_port(); ns = f"st{port}"
session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
procs = {m: subprocess.Popen([sys.executable, "/tmp/s10/stamp_srv.py", m, str(port), f"/tmp/s10/st_{m}.json"], stdin=subprocess.PIPE,
                             env=dict(os.environ, PYTHONPATH=ROOT), stderr=subprocess.DEVNULL) for m in modes}
disc = bc.Discovery(session, ns)
for m in modes:
    assert disc.wait_for(m, 30), m
ns_ = time.perf_counter_ns
D = []
import gc
GCC = []
gc.callbacks.append(lambda ph, info: GCC.append((ns_(), ph, info['generation'])))
orig_dec = wire.decode_target
def dec(b):
    D.append(ns_()); return orig_dec(b)
wire.decode_target = dec
scene = synthetic_scene("bench", seq=1, vehicles=50, road=1000)
payload = wire.encode_scene(scene)
def caller(m):
    if m == "service":
        rp = bc.RemotePlanner(session, disc, m, ns, timeout_s=5.0); rp.reset("bench", 0)
        return rp.plan
    key = wire.plan_key(ns, m, "x")
    def plan(scene):
        for r in session.get(key, payload=payload, encoding=wire.SCENE_ENCODING, timeout=5.0, express=True,
                             consolidation=zenoh.ConsolidationMode.NONE, priority=zenoh.Priority.INTERACTIVE_HIGH):
            wire.decode_target(r.ok.payload.to_bytes()); return
    return plan
calls = {m: caller(m) for m in modes}
C = {m: [] for m in modes}  # (c0, cdec, c1, index in server stamps)
idx = {m: 0 for m in modes}
seq = 0
for rnd in range(rounds + 1):
    for m in modes:
        f = calls[m]
        for _ in range(block):
            seq += 1; scene.seq = seq
            c0 = ns_(); f(scene); c1 = ns_()
            if rnd > 0:
                C[m].append((c0, D[-1], c1, idx[m]))
            idx[m] += 1
for p in procs.values():
    p.stdin.close(); p.wait(10)
disc.close(); session.close()
raw = {}
def pc(a): a = np.asarray(a) / 1e6; return f"{np.percentile(a,50):6.3f} / {np.percentile(a,90):6.3f} / {np.percentile(a,99):6.3f}"
print(f"p50 / p90 / p99 ms, {rounds} rounds x {block} calls per server")
for m in modes:
    s = json.load(open(f"/tmp/s10/st_{m}.json"))
    c = np.array(C[m]); i = c[:, 3]
    E, R0, R1, TID = (np.asarray(s[k])[i] for k in ("E", "R0", "R1", "TID"))
    raw[m] = dict(c=c, E=E, R0=R0, R1=R1, TID=TID, GCT=np.asarray(s['GCT'] or [[0,'x',0]], dtype=object))
    print(f'   client gc events {len(GCC)//2}, server gc events {len(s["GCT"])//2}, server threads {sorted(set(TID.tolist()))}')
    print(f"== {m}: server gc collections {[g['collections'] for g in s['gc']]}")
    for name, a in (("total", c[:, 2] - c[:, 0]), ("client start -> server callback", E - c[:, 0]),
                    ("server callback -> reply", R0 - E), ("reply+final (zenoh)", R1 - R0),
                    ("reply -> client has bytes", c[:, 1] - R0), ("client decode+return", c[:, 2] - c[:, 1])):
        print(f"  {name:<34} {pc(a)}")

