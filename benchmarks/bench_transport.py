"""Transport benchmark: what Zenoh costs the bridge per tick, for a realistic scene.

    p2dbm bench transport [--n 2000]        (or: python benchmarks/bench_transport.py)

Scene: 50 vehicles, 1000 road points (fixtures/scenes.py). Prints p50/p99 of
  encode / decode             the scene codec alone (wire.encode_scene / decode_scene)
  bare get                    session.get of the scene to a queryable in another process that
                              answers a fixed target at once (zenoh's own floor on this machine)
  bare get + decode           the same queryable decoding and validating the scene first
  round trip, echo planner    RemotePlanner.plan end to end (encode, query, service decode and
                              validation, a planner that answers at once, reply, decode) to a
                              `p2dbm serve` in another process over tcp loopback; the service's
                              counts follow (how many it answered on zenoh's receive thread,
                              without a worker hand-off: all but the first 32 of a fast planner)
  autopilot in-process        planners.make("autopilot").plan(scene)
  autopilot over Zenoh        the same planner behind the service, and the ratio remote/in-process
Target: round trip p99 <= 1 ms. Numbers depend on the machine's load; rerun to compare.

--pin: this process (the client, with zenoh's threads) on one CPU and every server process on
another (os.sched_setaffinity; the first two CPUs this process may use), so that no thread of a
round trip wakes up on, or moves to, another CPU. For comparison only: `p2dbm serve` and the
bridge do not pin themselves (a pinned planner would keep its torch threads on one CPU).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fixtures.scenes import synthetic_scene  # noqa: E402
from planner_service import wire  # noqa: E402


def _echo_factory():
    from planner_service.planners.base import Planner

    class BenchEcho(Planner):
        name = "bench_echo"

        def plan(self, scene):
            return wire.Target(scene.run_id, scene.seq, 1.0, 0.0, 0.0, scene.ego_speed_mps)

    return BenchEcho()


def _pcts(xs: list[float]) -> dict[str, float]:
    import numpy as np

    a = np.asarray(xs) * 1e3  # ms
    return {"p50_ms": round(float(np.percentile(a, 50)), 4), "p99_ms": round(float(np.percentile(a, 99)), 4)}


def _time(fn, n: int, warmup: int) -> list[float]:
    out = []
    for i in range(n + warmup):
        t0 = time.perf_counter()
        fn(i)
        if i >= warmup:
            out.append(time.perf_counter() - t0)
    return out


def _bare_serve(port: int, decode: bool) -> None:
    """The far side of `bare get`: one queryable on zenoh's receive thread, no planner service."""
    import zenoh

    from planner_service import transport

    session, _ = transport.open_session(connect=[f"tcp/127.0.0.1:{port}"])
    key = wire.plan_key("bare", "bare", "x")
    body = wire.encode_target(wire.Target("bench", 1, 1.0, 0.0, 0.0, 5.0))

    def on_query(q) -> None:
        transport.keep_thread_state()  # as the service does
        with q:
            if decode:
                wire.decode_scene(q.payload.to_bytes())
            q.reply(key, body, encoding=wire.TARGET_ENCODING, express=True)

    session.declare_queryable(key, zenoh.handlers.Callback(on_query, indirect=False), complete=True)
    token = session.liveliness().declare_token(wire.alive_key("bare", "bare", "x"))
    sys.stdin.read()  # until the benchmark closes our stdin
    token.undeclare()
    session.close()


PIN_ENV = "P2DBM_BENCH_CPU"
"""Set by --pin for the server processes: the CPU each one pins itself to at start."""


def pin_cpus() -> tuple[int, int]:
    """(client CPU, server CPU) for --pin: the first two CPUs this process may use (one, twice)."""
    cpus = sorted(os.sched_getaffinity(0))
    return cpus[0], cpus[1 if len(cpus) > 1 else 0]


def _pin_from_env() -> None:
    cpu = os.environ.get(PIN_ENV)
    if cpu:
        os.sched_setaffinity(0, {int(cpu)})


def _bare_times(n: int, warmup: int, payload: bytes, decode: bool) -> list[float]:
    import zenoh

    from bridge.client import Discovery
    from planner_service import transport

    port = transport.free_port()
    session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
    proc = subprocess.Popen([sys.executable, str(Path(__file__)), "--bare", str(port), str(int(decode))],
                            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL)
    discovery = Discovery(session, "bare")
    try:
        if not discovery.wait_for("bare", 30.0):
            raise RuntimeError("bare queryable did not come up")
        key = wire.plan_key("bare", "bare", "x")

        def call(i: int) -> None:
            for r in session.get(key, payload=payload, encoding=wire.SCENE_ENCODING, timeout=5.0, express=True,
                                 consolidation=zenoh.ConsolidationMode.NONE, priority=zenoh.Priority.INTERACTIVE_HIGH):
                wire.decode_target(r.ok.payload.to_bytes())
                return

        return _time(call, n, warmup)
    finally:
        proc.stdin.close()  # type: ignore[union-attr]
        proc.wait(5)
        discovery.close()
        session.close()


def _remote_times(planner: str, n: int, warmup: int, scene: wire.Scene, info: dict | None = None) -> list[float]:
    """RemotePlanner.plan times to a fresh `p2dbm serve --planner planner`; `info` gets the
    service's counts afterwards (requests, errors, answered_inline)."""
    from bridge.client import Discovery, RemotePlanner, query_info
    from planner_service import transport

    port = transport.free_port()
    ns = f"bench{port}"
    session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
    cmd = [sys.executable, str(Path(__file__)), "--serve", "serve", "--planner", planner, "--namespace", ns,
           "--connect", f"tcp/127.0.0.1:{port}", "--workers", "1"]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    discovery = Discovery(session, ns)
    try:
        if not discovery.wait_for(planner, 30.0):
            raise RuntimeError(f"bench service did not come up: {proc.stderr.read().decode()[-500:] if proc.poll() is not None else ''}")
        remote = RemotePlanner(session, discovery, planner, ns, timeout_s=5.0)
        remote.reset(scene.run_id, 0)

        def call(i: int) -> None:
            scene.seq = i + 1  # a new tick each time: no reply cache
            remote.plan(scene)

        times = _time(call, n, warmup)
        got = query_info(session, ns, planner, remote._current or "", timeout_s=2.0) or {}
        if info is not None:
            info.update({k: got.get(k) for k in ("requests", "errors", "answered_inline")})
        return times
    finally:
        proc.terminate()
        proc.wait(5)
        discovery.close()
        session.close()


def run(n: int = 2000, warmup: int = 200, pin: bool = False) -> dict:
    from planner_service import planners

    pinned = None
    if pin:  # before the first session: zenoh's threads inherit this thread's CPU set
        pinned = pin_cpus()
        os.sched_setaffinity(0, {pinned[0]})
        os.environ[PIN_ENV] = str(pinned[1])  # the server processes pin themselves (no preexec_fn)

    scene = synthetic_scene("bench", seq=1, vehicles=50, road=1000)
    payload = wire.encode_scene(scene)
    target = wire.encode_target(wire.Target("bench", 1, 1.0, 0.0, 0.0, 5.0, mode_values=wire.np.zeros(6, wire.np.float32),
                                            plan=wire.np.zeros((8, 4), wire.np.float32)))
    autopilot = planners.make("autopilot")
    autopilot.reset("bench", 0)
    echo_info: dict = {}
    autopilot_info: dict = {}
    res = {
        "scene_bytes": len(payload), "n": n,
        "encode_scene": _pcts(_time(lambda i: wire.encode_scene(scene), n, warmup)),
        "decode_scene": _pcts(_time(lambda i: wire.decode_scene(payload), n, warmup)),
        "decode_target": _pcts(_time(lambda i: wire.decode_target(target), n, warmup)),
        "bare_get": _pcts(_bare_times(n, warmup, payload, decode=False)),
        "bare_get_decode": _pcts(_bare_times(n, warmup, payload, decode=True)),
        "round_trip_echo": _pcts(_remote_times("bench_echo", n, warmup, scene, echo_info)),
        "autopilot_inproc": _pcts(_time(lambda i: autopilot.plan(scene), n, warmup)),
        "autopilot_zenoh": _pcts(_remote_times("autopilot", n, warmup, scene, autopilot_info)),
        "service_echo": echo_info, "service_autopilot": autopilot_info,
        "pinned_cpus": list(pinned) if pinned else None,
    }
    res["ratio_zenoh_vs_inproc_p50"] = round(res["autopilot_zenoh"]["p50_ms"] / res["autopilot_inproc"]["p50_ms"], 3)
    res["ratio_zenoh_vs_inproc_p99"] = round(res["autopilot_zenoh"]["p99_ms"] / res["autopilot_inproc"]["p99_ms"], 3)
    res["target_round_trip_p99_le_1ms"] = res["round_trip_echo"]["p99_ms"] <= 1.0
    return res


def report(res: dict) -> str:
    lines = [f"scene: 50 vehicles, 1000 road points, {res['scene_bytes']} bytes; {res['n']} calls each (ms)"]
    if res.get("pinned_cpus"):
        lines.append(f"  --pin: this process on CPU {res['pinned_cpus'][0]}, the servers on CPU {res['pinned_cpus'][1]}")
    for k in ("encode_scene", "decode_scene", "decode_target", "bare_get", "bare_get_decode", "round_trip_echo",
              "autopilot_inproc", "autopilot_zenoh"):
        lines.append(f"  {k:<18} p50 {res[k]['p50_ms']:8.3f}   p99 {res[k]['p99_ms']:8.3f}")
    lines.append(f"  autopilot over Zenoh / in-process: p50 x{res['ratio_zenoh_vs_inproc_p50']}, "
                 f"p99 x{res['ratio_zenoh_vs_inproc_p99']}")
    for k in ("service_echo", "service_autopilot"):
        i = res[k]
        lines.append(f"  {k}: {i.get('requests')} requests, {i.get('errors')} errors, "
                     f"{i.get('answered_inline')} answered on zenoh's receive thread (no worker hand-off)")
    lines.append(f"  round trip p99 <= 1 ms: {'yes' if res['target_round_trip_p99_le_1ms'] else 'NO'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_transport", description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2000)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--json", action="store_true")
    p.add_argument("--pin", action="store_true", help="client on one CPU, servers on another (see above)")
    args = p.parse_args(argv)
    res = run(args.n, args.warmup, args.pin)
    print(json.dumps(res) if args.json else report(res))
    return 0


if __name__ == "__main__":
    _pin_from_env()
    if len(sys.argv) > 1 and sys.argv[1] == "--bare":
        _bare_serve(int(sys.argv[2]), sys.argv[3] == "1")
        sys.exit(0)
    if len(sys.argv) > 1 and sys.argv[1] == "--serve":  # the service side of the round trip
        from planner_service import planners

        planners.register("bench_echo")(_echo_factory)
        from p2dbm_cli import main as cli_main

        sys.exit(cli_main(sys.argv[2:]))
    os.environ.setdefault("PYTHONPATH", str(ROOT))
    sys.exit(main())
