"""Probe server: MODE in service|bare|baredec, connects to PORT, records perf_counter_ns stamps; dumps JSON to OUT when stdin closes."""
import gc, json, os, sys, time, threading
ROOT = os.environ["PYTHONPATH"]; sys.path.insert(0, ROOT)
mode, port, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
import zenoh
from planner_service import transport, wire
ns = f"st{port}"
session, _ = transport.open_session(connect=[f"tcp/127.0.0.1:{port}"])
E, R0, R1, TID, GCT = [], [], [], [], []
gc.callbacks.append(lambda ph, info: GCT.append((time.perf_counter_ns(), ph, info['generation'])))
ns_ = time.perf_counter_ns
import ctypes
_PINNED = set()
PIN = mode.endswith("p")
def pin():  # keep a Python thread state on this zenoh thread (PyGILState counter stays >= 1)
    if PIN:
        t = threading.get_ident()
        if t not in _PINNED:
            ctypes.pythonapi.PyGILState_Ensure(); _PINNED.add(t)
if mode.startswith("service"):
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    import bench_transport
    from planner_service import planners, service
    planners.register("bench_echo")(bench_transport._echo_factory)
    svc = service.PlannerService("bench_echo", name=mode, namespace=ns, workers=1, instance="x")
    orig_on, orig_resp = svc._on_plan, svc._respond
    DD, P0, P1 = [], [], []
    _dec = wire.decode_scene
    def dec(b, *a):
        r = _dec(b, *a); DD.append(ns_()); return r
    wire.decode_scene = dec
    _plan = svc._plan
    def plan(p, sc):
        P0.append(ns_()); r = _plan(p, sc); P1.append(ns_()); return r
    svc._plan = plan
    def on_plan(q):
        pin(); E.append(ns_()); TID.append(threading.get_native_id()); orig_on(q)
    def respond(q, ok, body):
        R0.append(ns_()); orig_resp(q, ok, body); R1.append(ns_())
    svc._on_plan, svc._respond = on_plan, respond
    svc.start(session)
else:
    key = wire.plan_key(ns, mode, "x")
    body = wire.encode_target(wire.Target("bench", 1, 1.0, 0.0, 0.0, 5.0))
    dec = mode.startswith("baredec")
    def on_query(q):
        pin(); E.append(ns_()); TID.append(threading.get_native_id())
        with q:
            if dec:
                wire.decode_scene(q.payload.to_bytes())
            R0.append(ns_())
            q.reply(key, body, encoding=wire.TARGET_ENCODING, express=True)
        R1.append(ns_())
    session.declare_queryable(key, zenoh.handlers.Callback(on_query, indirect=False), complete=True)
    token = session.liveliness().declare_token(wire.alive_key(ns, mode, "x"))
if mode == "servicew":  # the serve command's main loop: Event.wait(1.0)
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    while not stop.wait(1.0):
        pass
elif mode == "servicen":  # Event.wait() without a timeout
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    stop.wait()
elif mode == "services":  # time.sleep loop
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    while not stop.is_set():
        time.sleep(1.0)
else:
    sys.stdin.read()
json.dump({"E": E, "R0": R0, "R1": R1, "gc": gc.get_stats(), "TID": TID, "GCT": GCT, **({"DD": DD, "P0": P0, "P1": P1} if mode.startswith("service") else {})}, open(out, "w"))
os._exit(0)
