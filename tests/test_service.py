"""The planner service, for real: a `p2dbm serve` subprocess and a Zenoh session on loopback."""
from __future__ import annotations

import json
import signal

import numpy as np
import pytest

from fixtures.scenes import synthetic_scene
from fixtures.services import echo_target, malformed_requests, open_hub, serve, stop, wait_until
from planner_service import transport, wire

pytestmark = pytest.mark.integration


@pytest.fixture
def hub():
    port = transport.free_port()
    session = open_hub(port)
    yield session, port, f"t{port}"
    session.close()


def _discover(session, ns, name="echo", timeout_s=15.0):
    from bridge.client import Discovery

    d = Discovery(session, ns)
    found = d.wait_for(name, timeout_s)
    d.close()
    assert found, f"no {name} came up in {timeout_s} s"
    return found


def _get(session, key, payload, encoding=wire.SCENE_ENCODING, timeout=2.0):
    import zenoh

    return list(session.get(key, payload=payload, encoding=encoding, timeout=timeout,
                            consolidation=zenoh.ConsolidationMode.NONE))


def _plan(session, key, scene, encoding=wire.SCENE_ENCODING):
    """(True, Target) or (False, ErrorReply): the one reply to a plan query."""
    (r,) = _get(session, key, wire.encode_scene(scene), encoding=encoding)
    if r.ok is not None:
        assert str(r.ok.encoding) == wire.TARGET_ENCODING
        return True, wire.decode_target(r.ok.payload.to_bytes())
    assert str(r.err.encoding) == wire.ERROR_ENCODING
    return False, wire.decode_error(r.err.payload.to_bytes())


def test_a_scene_gets_its_target_a_bad_request_or_a_raising_planner_an_error_reply(hub):
    """Real queries to a served echo planner that raises at seq 2: its target for a scene, a
    `bad_encoding` error for scene bytes sent as JSON, a `planner_error` for the raise (and the
    same run is answered again afterwards), the decoder's code for a wrong schema, a NaN, a
    truncated payload."""
    session, port, ns = hub
    with serve(port, ns, name="e1", env={"ECHO_CRASH_AT": "2"}) as proc:
        (inst,) = _discover(session, ns, "e1")
        key = wire.plan_key(ns, "e1", inst)
        ok, target = _plan(session, key, synthetic_scene("run-a", seq=4))
        assert ok and (target.run_id, target.seq) == ("run-a", 4) and target.x_m == pytest.approx(1.04)
        ok, err = _plan(session, key, synthetic_scene("run-a", seq=4), encoding="application/json")
        assert not ok and err.code == "bad_encoding"
        ok, err = _plan(session, key, synthetic_scene("r", seq=2))
        assert not ok and err.code == "planner_error" and "crash requested" in err.message
        ok, target = _plan(session, key, synthetic_scene("r", seq=3))
        assert ok and target.seq == 3  # and it keeps serving the same run
        bad = dict(malformed_requests(17, seed=0))  # one payload of each kind
        for kind, code in (("wrong_schema", "bad_schema"), ("not_finite", "not_finite"), ("nan_scalar", "bad_field"),
                           ("truncated", "bad_msgpack")):
            (r,) = _get(session, key, bad[kind])
            assert r.err is not None and wire.decode_error(r.err.payload.to_bytes()).code == code, kind
        assert proc.poll() is None


def test_one_planner_per_run(hub):
    """Runs a, b, a: two planners (the service's info counts its runs), every request answered."""
    from bridge.client import query_info

    session, port, ns = hub
    with serve(port, ns, name="e2"):
        (inst,) = _discover(session, ns, "e2")
        key = wire.plan_key(ns, "e2", inst)
        for run in ("a", "b", "a"):
            ok, target = _plan(session, key, synthetic_scene(run, seq=1))
            assert ok and target.run_id == run
        info = query_info(session, ns, "e2", inst)
        assert info["planner"] == "echo" and info["runs"] == 2
        assert info["requests"] == 3 and info["errors"] == 0


def test_fuzz_every_malformed_request_gets_an_error_reply_then_a_valid_scene_works(hub):
    session, port, ns = hub
    with serve(port, ns, name="fz") as proc:
        (inst,) = _discover(session, ns, "fz")
        key = wire.plan_key(ns, "fz", inst)
        codes = {}
        n = 0
        for kind, payload in malformed_requests(1000, seed=7):
            replies = _get(session, key, payload)
            assert len(replies) == 1 and replies[0].err is not None, kind
            assert str(replies[0].err.encoding) == wire.ERROR_ENCODING, kind
            err = wire.decode_error(replies[0].err.payload.to_bytes())
            assert err.code in wire.ERROR_CODES, (kind, err)
            codes[err.code] = codes.get(err.code, 0) + 1
            n += 1
        for enc in ("application/json", "zenoh/bytes", "application/msgpack;scene/2"):
            (r,) = _get(session, key, wire.encode_scene(synthetic_scene()), encoding=enc)
            assert wire.decode_error(r.err.payload.to_bytes()).code == "bad_encoding"
            n += 1
        assert n >= 1000 and len(codes) >= 8
        scene = synthetic_scene("after-fuzz", seq=3)
        (r,) = _get(session, key, wire.encode_scene(scene))
        assert r.ok is not None and str(r.ok.encoding) == wire.TARGET_ENCODING
        got, want = wire.decode_target(r.ok.payload.to_bytes()), echo_target(scene)
        assert (got.run_id, got.seq, got.x_m, got.speed_mps) == (want.run_id, want.seq, want.x_m, want.speed_mps)
        np.testing.assert_array_equal(got.mode_values, want.mode_values)
        assert proc.poll() is None


def test_info_and_clean_sigterm(hub):
    from bridge.client import Discovery, query_info

    session, port, ns = hub
    with serve(port, ns, name="ap1", extra=("--instance", "i0")) as proc:
        d = Discovery(session, ns)
        assert d.wait_for("ap1", 15.0) == ["i0"]
        info = query_info(session, ns, "ap1", "i0")
        assert info["planner"] == "echo" and info["name"] == "ap1" and info["instance"] == "i0"
        assert info["schemas"] == {"request": "scene/1", "reply": "target/1", "error": "error/1"}
        json.dumps(info)
        stop(proc, signal.SIGTERM, timeout_s=10.0)  # generous: the figure is in benchmarks/bench_failover.py
        assert proc.returncode == 0
        wait_until(lambda: d.instances("ap1") == [], 10.0, "the token to be withdrawn")
        d.close()


def test_serve_rejects_an_unknown_planner_in_one_line(hub):
    session, port, ns = hub
    with serve(port, ns, planner="nope") as proc:
        out = proc.stdout.read().decode()
        assert proc.wait(10) == 2
    assert "unknown planner 'nope'" in out and "Traceback" not in out
