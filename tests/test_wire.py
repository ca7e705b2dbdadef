"""The wire contract: round trips, strict validation with stable codes, keys, error replies."""
from __future__ import annotations

import collections

import msgpack
import numpy as np
import pytest

from fixtures.scenes import synthetic_scene
from fixtures.services import malformed_requests
from planner_service import wire


def test_scene_round_trip_is_exact():
    s = synthetic_scene(run_id="r1", seq=7, seed=3)
    back = wire.decode_scene(wire.encode_scene(s))
    assert (back.run_id, back.seq, back.scenario, back.seed) == ("r1", 7, "synthetic", 3)
    for name in ("vehicles", "road", "road_mask", "vehicle_ids", "goal", "ego_world"):
        np.testing.assert_array_equal(getattr(back, name), getattr(s, name))
    assert back.vehicles.flags.writeable  # copies, not views over the message bytes


def test_target_round_trip_and_shape_checks():
    t = wire.Target("r", 3, 1.0, 0.5, 0.1, 8.0, mode=2, mode_values=np.ones(6, np.float32),
                    plan=np.zeros((8, 4), np.float32))
    back = wire.decode_target(wire.encode_target(t))
    assert (back.seq, back.mode, back.plan.shape) == (3, 2, (8, 4))
    t.plan = np.zeros((8, 3), np.float32)
    with pytest.raises(wire.WireError) as e:
        wire.decode_target(wire.encode_target(t))
    assert e.value.code == "bad_shape"


def test_every_malformed_request_is_rejected_with_a_stable_code():
    codes = collections.Counter()
    for kind, payload in malformed_requests(600, seed=1):
        with pytest.raises(wire.WireError) as e:
            wire.decode_scene(payload)
        assert e.value.code in wire.ERROR_CODES, (kind, e.value)
        codes[e.value.code] += 1
    assert {"bad_msgpack", "bad_schema", "missing_field", "bad_dtype", "bad_shape", "not_finite",
            "too_large", "bad_field", "no_ego"} <= set(codes)


def test_oversized_payload_is_rejected_before_parsing():
    with pytest.raises(wire.WireError) as e:
        wire.decode_scene(b"\x00" * (wire.MAX_PAYLOAD_BYTES + 1))
    assert e.value.code == "too_large"


def test_unknown_extra_fields_are_ignored():  # adding an optional field keeps the version
    d = msgpack.unpackb(wire.encode_scene(synthetic_scene()), raw=False)
    d["future_field"] = [1, 2]
    assert wire.decode_scene(msgpack.packb(d, use_bin_type=True)).num_vehicles == 50


def test_error_reply_round_trip_and_garbage():
    err = wire.decode_error(wire.encode_error("bad_shape", "road: wrong", seq=4))
    assert (err.code, err.message) == ("bad_shape", "road: wrong")
    assert wire.decode_error(b"\xc1junk").code == "bad_reply"


def test_key_expressions():
    assert wire.plan_key("p2dbm", "ap1", "ab12") == "p2dbm/planner/ap1/ab12/plan"
    assert wire.info_key("ns/x", "ap1", "ab12") == "ns/x/planner/ap1/ab12/info"
    assert wire.parse_alive_key("p2dbm", wire.alive_key("p2dbm", "ap1", "i1")) == ("ap1", "i1")
    assert wire.parse_alive_key("p2dbm", "other/alive/planner/a/b") is None
    assert wire.sim_key("p2dbm", "merge 1/seed*0", "scene") == "p2dbm/sim/merge_1_seed_0/scene"
    for bad in ("a/b", "*", "", "x" * 65, "$a"):
        with pytest.raises(ValueError):
            wire.check_chunk(bad, "name")
    with pytest.raises(ValueError):
        wire.check_namespace("a//b")


def test_pedestrian_columns_are_the_first_vehicle_columns():
    """Planners stack pedestrians under vehicles (planners/heuristic.py) and index both by name."""
    assert wire.VEHICLE_COLUMNS[: len(wire.PEDESTRIAN_COLUMNS)] == wire.PEDESTRIAN_COLUMNS
    assert wire.cols("pedestrians", "x_m", "width_m") == wire.cols("vehicles", "x_m", "width_m") == [0, 5]


def _target_cases():
    f4 = np.float32
    base = dict(run_id="r", seq=3, x_m=1.0, y_m=0.5, yaw_rad=0.1, speed_mps=8.0, mode=2,
                mode_values=np.ones(6, f4), plan=np.zeros((8, 4), f4), compute_ms=0.2)
    odd = {
        "run_id": ["", "x" * 256, "x" * 257],
        "seq": [0, 2**62, 2**62 + 1, True, 3.0],
        "x_m": [2, float("nan"), float("inf"), True, np.float32(1.5), np.float64(1.5)],
        "mode": [-1, False, 2.0],
        "mode_values": [np.zeros(0, f4), np.ones(6, np.float64), np.ones(6, ">f4"), np.ones(6, np.float16),
                        np.ones(6, np.int32), np.ones((2, 3), f4), np.array([1, np.nan], f4), np.ones(4097, f4),
                        np.ones(4096, f4), np.ones(12, f4)[::2]],
        "plan": [np.zeros((0, 4), f4), np.zeros((8, 3), f4), np.zeros(4, f4), np.zeros((1025, 4), f4),
                 np.zeros((1024, 4), f4), np.full((2, 4), np.inf, f4), np.zeros((2, 4, 1), f4)],
        "compute_ms": [0.0, float("-inf"), 3],
    }
    yield base
    for k, vs in odd.items():
        for v in vs:
            yield dict(base, **{k: v})


def test_the_senders_target_check_agrees_with_decoding_the_bytes():
    """check_encoded_target (the service's check before it replies) raises exactly what
    decode_target of the encoded bytes raises, with or without its shortcut for plain targets."""
    plain = 0
    for kw in _target_cases():
        t = wire.Target(**kw)
        try:
            body = wire.encode_target(t)
        except (TypeError, ValueError):
            continue
        try:
            wire.decode_target(body)
            want = None
        except wire.WireError as e:
            want = (e.code, e.message)
        try:
            wire.check_encoded_target(t, body)
            got = None
        except wire.WireError as e:
            got = (e.code, e.message)
        assert got == want, kw
        if wire._target_is_plain(t):
            plain += 1
            assert want is None, kw  # the shortcut is taken only where decoding succeeds
    assert plain >= 8


def test_the_fast_encoder_writes_the_general_encoders_bytes():
    """encode_scene / encode_target build the bytes without the intermediate maps where every
    field is plain; the bytes are those of packing the maps, and anything else takes that path."""
    def general(obj, schema):
        return wire._packb({"schema": schema, **wire._to_wire(obj)})

    for seed, (veh, road) in enumerate(((1, 1), (5, 40), (50, 1000), (100, 1024))):
        s = synthetic_scene(f"r{seed}", seq=seed, seed=seed, vehicles=veh, road=road)
        assert wire.encode_scene(s) == general(s, wire.SCENE_SCHEMA)
        s.road = np.asfortranarray(s.road)  # not C-contiguous
        s.scenario = "x" * 300
        assert wire.encode_scene(s) == general(s, wire.SCENE_SCHEMA)
    s = synthetic_scene("odd", seq=1)
    for name, value in (("goal", np.zeros(3, ">f8")), ("road_mask", s.road_mask.astype(np.uint8))):
        odd = wire.Scene(**dict(s.__dict__, **{name: value}))
        assert wire._pack_fast(odd, wire.SCENE_SCHEMA) is None
        assert wire.encode_scene(odd) == general(odd, wire.SCENE_SCHEMA)
    odd = wire.Scene(**dict(s.__dict__, seed=np.int64(3)))  # msgpack cannot pack it: the same error
    assert wire._pack_fast(odd, wire.SCENE_SCHEMA) is None
    with pytest.raises(TypeError):
        wire.encode_scene(odd)
    for kw in _target_cases():
        t = wire.Target(**kw)
        try:
            want = general(t, wire.TARGET_SCHEMA)
        except (TypeError, ValueError):
            continue
        assert wire.encode_target(t) == want, kw
    with pytest.raises(OverflowError):
        wire.encode_target(wire.Target("r", 2**64, 0.0, 0.0, 0.0, 0.0))
