"""How long does session.get() itself take (before iterating), by option set; bare queryable in another process."""
import os, subprocess, sys, time
import numpy as np
ROOT = sys.argv[1]; sys.path.insert(0, ROOT); N = int(sys.argv[2])
import zenoh
from planner_service import transport, wire
import bridge.client as bc
from tests.synthetic import synthetic_scene
port = transport.free_port()
session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
MODE = sys.argv[3]
proc = subprocess.Popen([sys.executable, "/tmp/s10/stamp_srv.py", MODE, str(port), "/tmp/s10/gc_srv.json"], stdin=subprocess.PIPE,
                        stdout=subprocess.DEVNULL, env=dict(os.environ, PYTHONPATH=ROOT))
ns = f"st{port}"; disc = bc.Discovery(session, ns); assert disc.wait_for(MODE, 30)
key = wire.plan_key(ns, MODE, "x")
payload = wire.encode_scene(synthetic_scene("bench", seq=1, vehicles=50, road=1000))
scn = synthetic_scene("bench", seq=1, vehicles=50, road=1000)
seqc = [0]
kz = zenoh.KeyExpr(key); enc = zenoh.Encoding(wire.SCENE_ENCODING)
variants = {
    "current (all options)": lambda p: session.get(key, payload=p, encoding=wire.SCENE_ENCODING, timeout=5.0, express=True,
                                                   consolidation=zenoh.ConsolidationMode.NONE, priority=zenoh.Priority.INTERACTIVE_HIGH),
    "KeyExpr+Encoding objects": lambda p: session.get(kz, payload=p, encoding=enc, timeout=5.0, express=True,
                                                      consolidation=zenoh.ConsolidationMode.NONE, priority=zenoh.Priority.INTERACTIVE_HIGH),
    "no timeout": lambda p: session.get(key, payload=p, encoding=wire.SCENE_ENCODING, express=True,
                                        consolidation=zenoh.ConsolidationMode.NONE, priority=zenoh.Priority.INTERACTIVE_HIGH),
    "no express": lambda p: session.get(key, payload=p, encoding=wire.SCENE_ENCODING, timeout=5.0,
                                        consolidation=zenoh.ConsolidationMode.NONE, priority=zenoh.Priority.INTERACTIVE_HIGH),
    "default priority": lambda p: session.get(key, payload=p, encoding=wire.SCENE_ENCODING, timeout=5.0, express=True,
                                              consolidation=zenoh.ConsolidationMode.NONE),
}
res = {k: ([], []) for k in variants}
for rnd in range(N // 50 + 1):
    for name, f in variants.items():
        for size, p in (("40KB", wire.encode_scene(scn)),):
            for i in range(50):
                seqc[0] += 1; scn.seq = seqc[0]; p = wire.encode_scene(scn)
                t0 = time.perf_counter(); h = f(p); t1 = time.perf_counter()
                for r in h:
                    r.ok.payload.to_bytes(); break
                t2 = time.perf_counter()
                if rnd and i:
                    res[name][0].append(t1 - t0); res[name][1].append(t2 - t0)
proc.stdin.close(); proc.wait(5); disc.close(); session.close()
print("p50 / p99 ms: the get() call itself | the whole round trip")
for name, (a, b) in res.items():
    a, b = np.asarray(a) * 1e3, np.asarray(b) * 1e3
    print(f"  {name:<28} {np.percentile(a,50):6.3f} / {np.percentile(a,99):6.3f} | {np.percentile(b,50):6.3f} / {np.percentile(b,99):6.3f}")
