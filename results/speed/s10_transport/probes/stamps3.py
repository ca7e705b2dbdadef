"""Fine stamps of RemotePlanner.plan against the stamp_srv service. usage: stamps3.py ROOT N"""
import json, os, subprocess, sys, time
import numpy as np
ROOT = sys.argv[1]; sys.path.insert(0, ROOT); N = int(sys.argv[2])
import zenoh
from planner_service import transport, wire
import bridge.client as bc
from tests.synthetic import synthetic_scene
port = transport.free_port(); ns = f"st{port}"
session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
p = subprocess.Popen([sys.executable, "/tmp/s10/stamp_srv.py", "service", str(port), "/tmp/s10/s3_service.json"], stdin=subprocess.PIPE,
                     env=dict(os.environ, PYTHONPATH=ROOT), stderr=subprocess.DEVNULL)
disc = bc.Discovery(session, ns); assert disc.wait_for("service", 30)
ns_ = time.perf_counter_ns
S = {k: [] for k in ("e0", "e1", "g0", "g1", "d0", "d1")}
_enc, _dect = wire.encode_scene, wire.decode_target
def enc(s):
    S["e0"].append(ns_()); r = _enc(s); S["e1"].append(ns_()); return r
def dect(b):
    S["d0"].append(ns_()); r = _dect(b); S["d1"].append(ns_()); return r
wire.encode_scene, wire.decode_target = enc, dect
class Proxy:
    def __init__(self, s): self.s = s
    def get(self, *a, **k):
        S["g0"].append(ns_()); r = self.s.get(*a, **k); S["g1"].append(ns_()); return r
rp = bc.RemotePlanner(Proxy(session), disc, "service", ns, timeout_s=5.0); rp.reset("bench", 0)
scene = synthetic_scene("bench", seq=1, vehicles=50, road=1000)
C0, C1 = [], []
for i in range(N + 200):
    scene.seq = i + 1
    c0 = ns_(); rp.plan(scene); c1 = ns_()
    C0.append(c0); C1.append(c1)
p.stdin.close(); p.wait(10); disc.close(); session.close()
sv = json.load(open("/tmp/s10/s3_service.json"))
k = slice(200, None)
A = {n: np.asarray(v[k], dtype=np.int64) for n, v in S.items()}
c0, c1 = np.asarray(C0[k]), np.asarray(C1[k])
E, DD, P0, P1, R0, R1 = (np.asarray(sv[n][k], dtype=np.int64) for n in ("E", "DD", "P0", "P1", "R0", "R1"))
def pc(a): a = a / 1e6; return f"{np.percentile(a,50):6.3f} / {np.percentile(a,90):6.3f} / {np.percentile(a,99):6.3f}"
print(f"RemotePlanner.plan -> PlannerService (inline), {N} calls, p50 / p90 / p99 ms")
for name, a in (("total", c1 - c0), ("client: plan() entry -> encode", A["e0"] - c0), ("client: encode_scene", A["e1"] - A["e0"]),
                ("client: encode -> session.get", A["g0"] - A["e1"]), ("client: session.get call", A["g1"] - A["g0"]),
                ("get returned -> service callback", E - A["g1"]), ("service: to_bytes+decode_scene", DD - E),
                ("service: decode -> _plan", P0 - DD), ("service: _plan", P1 - P0), ("service: _plan -> reply", R0 - P1),
                ("service: reply + final", R1 - R0), ("reply -> client decode_target", A["d0"] - R0),
                ("client: decode_target", A["d1"] - A["d0"]), ("client: decode -> return", c1 - A["d1"])):
    print(f"  {name:<36} {pc(a)}")
