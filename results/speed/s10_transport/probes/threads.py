"""Thread census: per-thread CPU and context switches of client and service, idle and over N calls."""
import os, sys, time, subprocess
from pathlib import Path
ROOT = Path(sys.argv[1]); sys.path.insert(0, str(ROOT))
N = int(sys.argv[2]) if len(sys.argv) > 2 else 2000
from planner_service import wire, transport
from bridge.client import Discovery, RemotePlanner
from tests.synthetic import synthetic_scene

def tasks(pid):
    out = {}
    for t in os.listdir(f"/proc/{pid}/task"):
        try:
            st = open(f"/proc/{pid}/task/{t}/stat").read()
            name = st[st.index("(")+1:st.rindex(")")]
            f = st.rsplit(")", 1)[1].split()
            cpu = (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
            s = open(f"/proc/{pid}/task/{t}/status").read().split("\n")
            v = int([l for l in s if l.startswith("voluntary_ctxt")][0].split()[1])
            nv = int([l for l in s if l.startswith("nonvoluntary_ctxt")][0].split()[1])
            out[t] = (name, cpu, v, nv)
        except OSError:
            pass
    return out

def diff(a, b, n):
    rows = []
    for t, (name, cpu, v, nv) in b.items():
        if t in a:
            _, c0, v0, nv0 = a[t]
            rows.append((name, t, (cpu - c0) / n * 1e6, (v - v0) / n, (nv - nv0) / n))
    rows.sort(key=lambda r: -r[2])
    return "\n".join(f"   {r[0]:<18} {r[1]:>7} cpu {r[2]:8.1f} us/call  vol {r[3]:6.2f}/call  invol {r[4]:6.3f}/call" for r in rows)

port = transport.free_port(); ns = f"th{port}"
session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
MODE = sys.argv[3] if len(sys.argv) > 3 else "service"
if MODE != "service":
    import zenoh
    proc = subprocess.Popen([sys.executable, str(ROOT / "benchmarks/bench_transport.py"), "--bare", str(port), str(int(MODE == "baredec"))],
                            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    ns = "bare"
else:
  proc = subprocess.Popen([sys.executable, str(ROOT / "benchmarks/bench_transport.py"), "--serve", "serve", "--planner", "bench_echo",
                         "--namespace", ns, "--connect", f"tcp/127.0.0.1:{port}", "--workers", "1"],
                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
disc = Discovery(session, ns)
assert disc.wait_for("bench_echo" if MODE == "service" else "bare", 30)
rp = RemotePlanner(session, disc, "bench_echo", ns, timeout_s=5.0)
if MODE != "service":
    payload = wire.encode_scene(synthetic_scene("bench", seq=1, vehicles=50, road=1000))
    key = wire.plan_key("bare", "bare", "x")
    class RP:
        def reset(self, *a): pass
        def plan(self, scene):
            for r in session.get(key, payload=payload, encoding=wire.SCENE_ENCODING, timeout=5.0, express=True,
                                 consolidation=zenoh.ConsolidationMode.NONE, priority=zenoh.Priority.INTERACTIVE_HIGH):
                wire.decode_target(r.ok.payload.to_bytes()); return
    rp = RP()
scene = synthetic_scene("bench", seq=1, vehicles=50, road=1000)
rp.reset("bench", 0)
for i in range(300):
    scene.seq = i + 1; rp.plan(scene)
me = os.getpid()
a_c, a_s = tasks(me), tasks(proc.pid); time.sleep(2.0); b_c, b_s = tasks(me), tasks(proc.pid)
print(f"idle 2 s (per second): client threads {len(b_c)}, service threads {len(b_s)}")
print(" client:\n" + diff(a_c, b_c, 2)); print(" service:\n" + diff(a_s, b_s, 2))
import gc
g0 = gc.get_stats()
a_c, a_s = tasks(me), tasks(proc.pid)
F0 = [int(open(f'/proc/{p}/stat').read().rsplit(')', 1)[1].split()[7]) for p in (me, proc.pid)]
t0 = time.perf_counter()
for i in range(N):
    scene.seq = 1000 + i; rp.plan(scene)
dt = time.perf_counter() - t0
flt = lambda pid: int(open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()[7])
b_c, b_s = tasks(me), tasks(proc.pid)
print(f"{N} calls, mean {dt/N*1e3:.3f} ms; client gc collections {[b['collections']-a['collections'] for a,b in zip(g0, gc.get_stats())]}")
print("minor faults per call: client %.2f service %.2f" % ((flt(me) - F0[0]) / N, (flt(proc.pid) - F0[1]) / N))
print(" client (per call):\n" + diff(a_c, b_c, N)); print(" service (per call):\n" + diff(a_s, b_s, N))
proc.terminate() if MODE == 'service' else proc.stdin.close(); proc.wait(5); disc.close(); session.close()
