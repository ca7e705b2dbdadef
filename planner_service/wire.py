"""The one wire contract between the bridge and every planner: Scene and Target.

Both sides import this module; nothing else defines message fields. It needs numpy and
msgpack only (no torch, no SUMO), so the bridge image can carry it.

Frames: every array of a Scene is in the **ego frame at the scene's tick**: origin at the
ego's reference point (the centre of its bounding box), x forward, y left, yaw in radians
relative to the ego heading, wrapped to [-pi, pi). Only `ego_world` is in SUMO's world frame,
for logging and rendering; a model must not read it.

Arrays are padded to fixed caps (see `Caps`) with a boolean mask per block (True = valid).
Padded rows are all zero. Column names carry their units; the tuples below are the docs.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

SCENE_SCHEMA = "scene/1"
TARGET_SCHEMA = "target/1"

# ---- columns of each block (units in the names; x/y/yaw in the ego frame) ----
VEHICLE_COLUMNS = ("x_m", "y_m", "yaw_rad", "speed_mps", "length_m", "width_m", "speed_limit_mps")
"""Vehicles: index 0 is always the ego (x = y = yaw = 0). Pose = bounding-box centre."""
ROAD_COLUMNS = (
    "x_m", "y_m", "yaw_rad", "lane_width_m", "in_junction", "can_change_left",
    "can_change_right", "speed_limit_mps",
)
"""Road points: lane centrelines resampled every `ROAD_SPACING_M`; flags are 0/1."""
LIGHT_COLUMNS = ("x_m", "y_m", "yaw_rad", "length_m", "width_m", "is_red", "is_yellow", "is_green")
"""Traffic lights: the box over the controlled lane end (the stop line), its state one-hot."""
STOP_COLUMNS = ("x_m", "y_m", "yaw_rad", "length_m", "width_m")
"""Stop signs: the box over the lane end at a stop-controlled link."""
PEDESTRIAN_COLUMNS = ("x_m", "y_m", "yaw_rad", "speed_mps", "length_m", "width_m")
ROUTE_COLUMNS = ("x_m", "y_m", "yaw_rad", "lane_width_m")
"""Route points along the ego's route ahead, every `ROUTE_SPACING_M`, nearest first."""

ROAD_SPACING_M = 4.0
ROUTE_SPACING_M = 2.0
OBS_RADIUS_M = 50.0
"""Vehicles, lights, stops and pedestrians are kept within this distance of the ego."""
ROAD_RADIUS_M = 100.0
"""Road points reach twice the observation radius, so a vehicle at 50 m still has its
50 nearest road points."""


@dataclass(frozen=True)
class Caps:
    """Fixed array lengths of a Scene (rows per block)."""

    vehicles: int = 100
    road: int = 1024
    lights: int = 10
    stops: int = 10
    pedestrians: int = 10
    route: int = 50

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if getattr(self, f.name) < 1:
                raise ValueError(f"Caps.{f.name} must be >= 1")


CAPS = Caps()

# block name -> (columns, cap attribute)
BLOCKS: dict[str, tuple[tuple[str, ...], str]] = {
    "vehicles": (VEHICLE_COLUMNS, "vehicles"),
    "road": (ROAD_COLUMNS, "road"),
    "lights": (LIGHT_COLUMNS, "lights"),
    "stops": (STOP_COLUMNS, "stops"),
    "pedestrians": (PEDESTRIAN_COLUMNS, "pedestrians"),
    "route": (ROUTE_COLUMNS, "route"),
}


def col(block: str, name: str) -> int:
    """Index of column `name` in `block`, e.g. col("vehicles", "speed_mps") == 3."""
    return BLOCKS[block][0].index(name)


def cols(block: str, *names: str) -> list[int]:
    """Indices of several columns, e.g. a box: cols("vehicles", "x_m", "y_m", "yaw_rad", "length_m", "width_m")."""
    return [col(block, n) for n in names]


@dataclass
class Scene:
    """One tick of the world as a planner sees it.

    Arrays (float32 unless noted), all in the ego frame:
      vehicles      [Nv, 7]  VEHICLE_COLUMNS, row 0 = ego
      vehicles_mask [Nv]     bool
      vehicle_ids   [Nv]     int32, stable per run (ego = 0, padding = -1)
      road          [Nr, 8]  ROAD_COLUMNS, nearest to the ego first
      lights        [Nl, 8], stops [Ns, 5], pedestrians [Np, 6], route [Nq, 4]
      <block>_mask  bool per row
      goal          [3]      x_m, y_m, yaw_rad of the goal in the ego frame
    Scalars: run_id, seq (tick index, 0-based), t_s (simulated time since the ego appeared),
    scenario, seed, dt_s (tick length), and ego_world = [x_m, y_m, yaw_rad, speed_mps]
    in SUMO's world frame (logging/rendering only).
    """

    run_id: str
    seq: int
    t_s: float
    vehicles: np.ndarray
    vehicles_mask: np.ndarray
    vehicle_ids: np.ndarray
    road: np.ndarray
    road_mask: np.ndarray
    lights: np.ndarray
    lights_mask: np.ndarray
    stops: np.ndarray
    stops_mask: np.ndarray
    pedestrians: np.ndarray
    pedestrians_mask: np.ndarray
    route: np.ndarray
    route_mask: np.ndarray
    goal: np.ndarray
    ego_world: np.ndarray
    scenario: str = ""
    seed: int = 0
    dt_s: float = 0.1

    @property
    def ego_speed_mps(self) -> float:
        return float(self.vehicles[0, col("vehicles", "speed_mps")])

    @property
    def num_vehicles(self) -> int:
        return int(self.vehicles_mask.sum())


def empty_scene(run_id: str = "", seq: int = 0, caps: Caps = CAPS) -> Scene:
    """A scene with every block padded and masked out (the ego row too)."""
    arrays: dict[str, np.ndarray] = {}
    for block, (cols, cap_name) in BLOCKS.items():
        n = getattr(caps, cap_name)
        arrays[block] = np.zeros((n, len(cols)), np.float32)
        arrays[block + "_mask"] = np.zeros(n, bool)
    return Scene(
        run_id=run_id, seq=seq, t_s=0.0, vehicle_ids=np.full(caps.vehicles, -1, np.int32),
        goal=np.zeros(3, np.float32), ego_world=np.zeros(4, np.float64), **arrays,
    )


@dataclass
class Target:
    """A planner's answer to one Scene.

    x_m, y_m, yaw_rad: the waypoint to steer to, in the ego frame of the answered scene,
    about 0.5 s ahead. speed_mps: the speed wanted there. Diagnostics: `mode` (chosen ego
    mode, -1 if none), `mode_values` [K] (value of every ego mode), `plan` [T, 4] (the planned
    ego trajectory, x_m, y_m, yaw_rad, speed_mps in the same ego frame), `compute_ms` (the
    planner's own time for this answer).
    """

    run_id: str
    seq: int
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    mode: int = -1
    mode_values: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    plan: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    compute_ms: float = 0.0


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


# ---- msgpack encoding: arrays as {dtype, shape, bytes}; never pickle ----
class WireError(ValueError):
    """A payload that does not satisfy the contract. `code` is stable, for error replies."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


_WIRE_DTYPE_STR: dict[np.dtype, str] = {}  # the allowed dtypes -> their dtype.str (filled below)


def _pack_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    s = _WIRE_DTYPE_STR.get(a.dtype)
    if s is not None:  # msgpack packs a C-contiguous memoryview as bin: the same bytes, one copy less
        return {"__nd__": True, "dtype": s, "shape": list(a.shape), "data": memoryview(a)}
    return {"__nd__": True, "dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def _to_wire(obj: Any) -> dict[str, Any]:
    names = _FIELD_NAMES.get(type(obj))
    if names is None:
        names = _FIELD_NAMES[type(obj)] = tuple(f.name for f in dataclasses.fields(obj))
    out: dict[str, Any] = {}
    d = obj.__dict__
    for name in names:
        v = d[name]
        out[name] = _pack_array(v) if isinstance(v, np.ndarray) else v
    return out


def encode_scene(scene: Scene) -> bytes:
    return _pack_fast(scene, SCENE_SCHEMA) or _packb({"schema": SCENE_SCHEMA, **_to_wire(scene)})


def encode_target(target: Target) -> bytes:
    return _pack_fast(target, TARGET_SCHEMA) or _packb({"schema": TARGET_SCHEMA, **_to_wire(target)})


_PLAIN_SCALARS = frozenset((str, int, float, bool, type(None)))
_ARRAY_HEADS: dict[tuple[str, tuple[int, ...]], bytes] = {}  # (dtype, shape) -> packed map up to the data
_MAX_ARRAY_HEADS = 1024
_FAST_HEADS: dict[tuple[type, str], bytes] = {}  # (class, schema) -> the packed map header and schema entry


def _pack_fast(obj: Any, schema: str) -> bytes | None:
    """The bytes of _packb({"schema": schema, **_to_wire(obj)}), built without the
    intermediate maps: each array's map up to its data is packed once per (dtype, shape)
    and reused, its data is the array's own memory; each run of scalar fields is packed as
    one list [name, value, ...] whose list header is cut off (msgpack is context-free: these
    are the bytes of the same entries in a map). None (take the general path) unless every
    field is an ndarray of an allowed dtype or a str, int, float, bool or None."""
    cls = type(obj)
    names = _FIELD_NAMES.get(cls)
    if names is None:
        return None
    packb = msgpack.packb
    head = _FAST_HEADS.get((cls, schema))
    if head is None:
        head = _FAST_HEADS[(cls, schema)] = (
            msgpack.Packer().pack_map_header(len(names) + 1) + _packb("schema") + _packb(schema))
    d = obj.__dict__
    parts: list[Any] = [head]
    append = parts.append
    run: list[Any] = []  # the pending scalar entries, name, value, name, value, ...
    heads = _ARRAY_HEADS
    plain = _PLAIN_SCALARS
    ndarray = np.ndarray
    try:
        for name in names:
            v = d[name]
            t = type(v)
            if t is ndarray:
                a = np.ascontiguousarray(v)
                dts = _WIRE_DTYPE_STR.get(a.dtype)
                if dts is None:
                    return None
                if run:
                    append(packb(run, use_bin_type=True)[1 if len(run) < 16 else 3:])
                    run = []
                k = (dts, a.shape)
                h = heads.get(k)
                if h is None:
                    n = a.nbytes
                    h = _packb({"__nd__": True, "dtype": dts, "shape": list(a.shape), "data": bytes(n)})
                    h = h[:len(h) - n]  # the array's map up to its data
                    if len(heads) < _MAX_ARRAY_HEADS:
                        heads[k] = h
                append(_PACKED_NAMES.get(name) or _packed_name(name))
                append(h)
                append(memoryview(a))
            elif t in plain:
                run.append(name)
                run.append(v)
            else:
                return None
        if run:
            append(packb(run, use_bin_type=True)[1 if len(run) < 16 else 3:])
    except Exception:  # e.g. an int out of msgpack's range: the general path raises it
        return None
    return b"".join(parts)


_PACKED_NAMES: dict[str, bytes] = {}


def _packed_name(name: str) -> bytes:
    b = _PACKED_NAMES.get(name)
    if b is None:
        b = _PACKED_NAMES[name] = _packb(name)
    return b


_ALLOWED_DTYPES = {"<f4", "<f8", "|b1", "<i4", "<i8"}
_DTYPES = {s: np.dtype(s) for s in _ALLOWED_DTYPES}
_WIRE_DTYPE_STR.update({dt: dt.str for dt in _DTYPES.values()})
_SCENE_FLOAT_BLOCKS = tuple(BLOCKS) + ("goal",)
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024


MAX_NDIM = 4


def _check_array(name: str, v: Any, max_elems: int) -> tuple[np.dtype, list[int], bytes, int]:
    """(dtype, shape, data, elements) of a {__nd__, dtype, shape, data} map, checked in this
    order (the first failure is the error): the map (bad_field), the dtype (bad_dtype), the
    shape (bad_shape), the data's type (bad_field), the element count (too_large), the data's
    length (bad_shape)."""
    if not isinstance(v, dict) or v.get("__nd__") is not True:
        raise WireError("bad_field", f"{name}: expected an array {{dtype, shape, data}}")
    dtype = v.get("dtype")
    dt = _DTYPES.get(dtype) if type(dtype) is str else None  # noqa: E721 (str subclasses: the slow path)
    if dt is None:
        if not isinstance(dtype, str) or dtype not in _ALLOWED_DTYPES:
            raise WireError("bad_dtype", f"{name}: dtype {dtype!r:.40} not allowed")
        dt = np.dtype(dtype)
    shape = v.get("shape")
    if not isinstance(shape, list) or len(shape) > MAX_NDIM:
        raise WireError("bad_shape", f"{name}: shape {shape!r:.60} invalid")
    n = 1
    for s in shape:
        if type(s) is not int or not 0 <= s <= max_elems:  # noqa: E721 (bool is not a size)
            raise WireError("bad_shape", f"{name}: shape {shape!r:.60} invalid")
        n *= s
    data = v.get("data")
    if not isinstance(data, (bytes, bytearray)):
        raise WireError("bad_field", f"{name}: data must be bytes")
    if n > max_elems:
        raise WireError("too_large", f"{name}: {n} elements > cap {max_elems}")
    if len(data) != n * dt.itemsize:
        raise WireError("bad_shape", f"{name}: {len(data)} bytes do not match shape {shape} of {dtype}")
    return dt, shape, data, n


def _unpack_array(name: str, v: Any, max_elems: int = 1 << 20) -> np.ndarray:
    """The array of a {__nd__, dtype, shape, data} map (see _check_array), a writable copy."""
    dt, shape, data, _ = _check_array(name, v, max_elems)
    return np.frombuffer(data, dt).reshape(shape).copy()


_F32 = np.dtype(np.float32)
_BOOL = np.dtype(bool)
_I32 = np.dtype(np.int32)
_PAD = bytes(8)


def _materialize(checked: list[tuple[str, np.dtype, list[int], bytes, int]], kw: dict[str, Any]) -> bool:
    """The checked arrays as writable arrays over **one** fresh buffer (one copy of the message's
    bytes instead of one per array), float32 arrays first and back to back, so that one
    isfinite over that run stands for all of them. Each array starts at a multiple of its
    item size. Returns whether every float32 array is finite."""
    order = [c for c in checked if c[1] is _F32]  # float32 first, each group in field order
    if len(order) != len(checked):
        order += [c for c in checked if c[1] is not _F32]
    parts: list[bytes] = []
    offsets: list[int] = []
    off = n_f32 = 0
    for _, dt, _, data, n in order:
        pad = -off % dt.itemsize
        if pad:
            parts.append(_PAD[:pad])
            off += pad
        offsets.append(off)
        parts.append(data)
        off += len(data)
        if dt is _F32:
            n_f32 += n
    buf = bytearray().join(parts)
    ndarray = np.ndarray
    for (name, dt, shape, _, n), o in zip(order, offsets):
        kw[name] = ndarray(shape, dt, buf, o)  # a writable view, already of its shape
    return bool(np.isfinite(np.frombuffer(buf, _F32, n_f32)).all()) if n_f32 else True


def _packb(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _unpack(data: bytes, schema: str) -> dict[str, Any]:
    exact = type(data) is bytes  # noqa: E721 (bytes needs no copy: the common case)
    if not exact and not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError("bad_payload", "payload must be bytes")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError("too_large", f"payload of {len(data)} bytes > {MAX_PAYLOAD_BYTES}")
    if not exact:
        data = bytes(data)
    try:
        msg = msgpack.unpackb(data, raw=False, strict_map_key=True, max_bin_len=MAX_PAYLOAD_BYTES)
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise WireError("bad_msgpack", f"not valid msgpack ({type(e).__name__})") from None
    if not isinstance(msg, dict):
        raise WireError("bad_payload", "payload must be a msgpack map")
    got = msg.get("schema")
    if got != schema:
        raise WireError("bad_schema", f"schema {got!r}, expected {schema!r}")
    return msg


def _field_value(msg: dict[str, Any], f: dataclasses.Field, where: str) -> Any:
    if f.name not in msg:
        if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            return f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        raise WireError("missing_field", f"{where}: field {f.name!r} missing")
    return msg[f.name]


def _check_scalar(name: str, v: Any, kind: type) -> Any:
    if kind is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise WireError("bad_field", f"{name}: expected a finite number, got {v!r:.40}")
        return float(v)
    if kind is int:
        if isinstance(v, bool) or not isinstance(v, int) or abs(v) > 2**62:
            raise WireError("bad_field", f"{name}: expected an integer")
        return v
    if not isinstance(v, str) or len(v) > 256:
        raise WireError("bad_field", f"{name}: expected a string of at most 256 characters")
    return v


_KINDS = {"str": str, "int": int, "float": float}
_ARRAY = None  # the kind of an array field in the decode plans below


def _decode_plan(cls: type) -> tuple[tuple[dataclasses.Field, Any], ...]:
    """(field, kind) per field of a wire dataclass: kind is str, int, float or _ARRAY."""
    return tuple((f, _KINDS.get(f.type)) for f in dataclasses.fields(cls))  # type: ignore[arg-type]


_MISSING = object()


def _decode_fields(msg: dict[str, Any], plan: tuple[tuple[dataclasses.Field, Any], ...], where: str,
                   max_elems: int, checked: list | None = None) -> dict[str, Any]:
    """The dataclass keywords of a decoded message: every field checked (see _check_scalar and
    _check_array), in field order; the common cases (exact types, in range) take the short
    path. With `checked`, array fields are only checked and appended there as
    (name, dtype, shape, data, elements), for _materialize; else they are copied at once."""
    kw: dict[str, Any] = {}
    get = msg.get
    for f, kind in plan:
        name = f.name
        v = get(name, _MISSING)
        if v is _MISSING:
            v = _field_value(msg, f, where)  # the default, or missing_field
            if isinstance(v, np.ndarray):
                kw[name] = v
                continue
        t = type(v)
        if kind is _ARRAY:
            if checked is None:
                kw[name] = _unpack_array(name, v, max_elems)
            else:
                checked.append((name, *_check_array(name, v, max_elems)))
        elif t is kind and (t is not float or math.isfinite(v)) and (
                t is not int or -(2**62) <= v <= 2**62) and (t is not str or len(v) <= 256):
            kw[name] = v
        else:
            kw[name] = _check_scalar(name, v, kind)
    return kw


_SCENE_PLAN = _decode_plan(Scene)
_TARGET_PLAN = _decode_plan(Target)


def decode_scene(data: bytes, caps: Caps = CAPS) -> Scene:
    """Decode and validate a Scene; raises WireError with a stable code on any violation.

    Its arrays are writable and share one buffer, a copy of the message's bytes."""
    msg = _unpack(data, SCENE_SCHEMA)
    checked: list = []
    kw = _decode_fields(msg, _SCENE_PLAN, "scene", 1 << 20, checked)
    f32_finite = _materialize(checked, kw)
    s = Scene(**kw)
    _validate_scene(s, caps, f32_finite)
    return s


_BLOCK_CHECKS = tuple((block, block + "_mask", len(cols), cap_name) for block, (cols, cap_name) in BLOCKS.items())


def _all_finite(a: np.ndarray) -> bool:
    return bool(np.isfinite(a).all())


def validate_scene(s: Scene, caps: Caps = CAPS) -> None:
    """Shapes, dtypes, caps and finiteness of every array of a Scene."""
    _validate_scene(s, caps, False)


def _validate_scene(s: Scene, caps: Caps, f32_finite: bool) -> None:
    """validate_scene; f32_finite: every float32 array of `s` is known to be finite (checked at once)."""
    d = s.__dict__
    for block, mask, ncols, cap_name in _BLOCK_CHECKS:
        a, m = d[block], d[mask]
        cap = getattr(caps, cap_name)
        shape = a.shape
        if len(shape) != 2 or shape[1] != ncols or a.dtype != _F32:
            raise WireError("bad_shape", f"{block}: expected float32 [N<={cap}, {ncols}], got {a.dtype} {list(a.shape)}")
        if shape[0] > cap:
            raise WireError("too_large", f"{block}: {shape[0]} rows > cap {cap}")
        if m.dtype != _BOOL or m.shape != (shape[0],):
            raise WireError("bad_shape", f"{block}_mask: expected bool [{shape[0]}], got {m.dtype} {list(m.shape)}")
        if not f32_finite and not _all_finite(a):
            raise WireError("not_finite", f"{block}: NaN or inf values")
    if s.vehicle_ids.dtype != _I32 or s.vehicle_ids.shape != (s.vehicles.shape[0],):
        raise WireError("bad_shape", "vehicle_ids: expected int32 [Nv]")
    for name, n in (("goal", 3), ("ego_world", 4)):
        a = d[name]
        if a.shape != (n,) or a.dtype.kind != "f" or not (f32_finite and a.dtype == _F32 or _all_finite(a)):
            raise WireError("bad_shape", f"{name}: expected {n} finite floats")
    if s.vehicles.shape[0] == 0 or not s.vehicles_mask[0]:
        raise WireError("no_ego", "vehicles row 0 must be the (valid) ego")
    if not 0 < s.dt_s <= 1.0:
        raise WireError("bad_field", f"dt_s {s.dt_s} out of (0, 1]")
    if s.seq < 0:
        raise WireError("bad_field", f"seq {s.seq} must be >= 0")


TARGET_MAX_ELEMS = 4096
"""Elements per array of a Target (and per dimension)."""
_TARGET_FLOATS = ("x_m", "y_m", "yaw_rad", "speed_mps", "compute_ms")
_TARGET_ARRAYS = (("mode_values", 1, None), ("plan", 2, 4))


def decode_target(data: bytes) -> Target:
    msg = _unpack(data, TARGET_SCHEMA)
    t = Target(**_decode_fields(msg, _TARGET_PLAN, "target", TARGET_MAX_ELEMS))
    _validate_target_arrays(t)  # the scalars were checked (finite floats) by _decode_fields
    return t


def validate_target(t: Target) -> None:
    """Shapes, dtypes and finiteness of a Target's diagnostics (scalars are checked on decode)."""
    _validate_target_arrays(t)
    for name in _TARGET_FLOATS:
        if not math.isfinite(getattr(t, name)):
            raise WireError("not_finite", f"target.{name}: NaN or inf")


def _validate_target_arrays(t: Target) -> None:
    for name, ndim, width in _TARGET_ARRAYS:
        a = getattr(t, name)
        if not isinstance(a, np.ndarray) or a.dtype.kind != "f" or a.ndim != ndim or (width and a.shape[1] != width):
            want = "[K]" if ndim == 1 else "[T, 4]"
            raise WireError("bad_shape", f"target.{name}: expected float {want}")
        if a.size and not _all_finite(a):
            raise WireError("not_finite", f"target.{name}: NaN or inf")


_INT_LIMIT = 2**62
_FLOAT_WIRE = ("<f4", "<f8")


def _target_is_plain(t: Target) -> bool:
    """True if every field of `t` is of a type that decode_target keeps as it is: a str of at
    most 256 characters, ints within +-2**62 (not bool), finite floats (exactly float), and
    float32/float64 ndarrays of the right rank, width and size, all finite. encode_target(t)
    then decodes for certain (see check_encoded_target). False: not known."""
    d = t.__dict__
    rid, seq, mode = d["run_id"], d["seq"], d["mode"]
    if (type(rid) is not str or len(rid) > 256 or type(seq) is not int or type(mode) is not int  # noqa: E721
            or not -_INT_LIMIT <= seq <= _INT_LIMIT or not -_INT_LIMIT <= mode <= _INT_LIMIT):
        return False
    isfinite = math.isfinite
    for name in _TARGET_FLOATS:
        v = d[name]
        if type(v) is not float or not isfinite(v):  # noqa: E721
            return False
    for name, ndim, width in _TARGET_ARRAYS:
        a = d[name]
        if (type(a) is not np.ndarray or _WIRE_DTYPE_STR.get(a.dtype) not in _FLOAT_WIRE or a.ndim != ndim  # noqa: E721
                or (width and a.shape[1] != width) or a.size > TARGET_MAX_ELEMS
                or any(n > TARGET_MAX_ELEMS for n in a.shape) or (a.size and not _all_finite(a))):
            return False
    return True


def check_encoded_target(t: Target, body: bytes) -> None:
    """Raise what decode_target(body) raises, for body = encode_target(t): the sender's check
    that a client will accept it. A plain Target (`_target_is_plain`: the usual planner's
    answer) needs no decode, since encode_target writes every field as it is and the
    decoder accepts those types and values unchanged; anything else is decoded."""
    if not _target_is_plain(t):
        decode_target(body)


# ---- error replies: {schema, code, message}, sent with Query.reply_err ----
ERROR_SCHEMA = "error/1"
ERROR_CODES = (
    # the request did not satisfy the contract (from decode_scene)
    "bad_payload", "bad_msgpack", "bad_schema", "missing_field", "bad_field", "bad_dtype",
    "bad_shape", "too_large", "not_finite", "no_ego",
    # the request's Zenoh encoding names another schema than scene/1
    "bad_encoding",
    # the planner raised, or returned a Target that breaks the contract
    "planner_error",
    # the service's request queue is full
    "overloaded",
)
"""Stable error codes of an error reply; clients may branch on them."""


def encode_error(code: str, message: str, seq: int | None = None) -> bytes:
    msg: dict[str, Any] = {"schema": ERROR_SCHEMA, "code": code, "message": message[:1000]}
    if seq is not None:
        msg["seq"] = seq
    return msgpack.packb(msg, use_bin_type=True)


def decode_error(data: bytes) -> WireError:
    """The WireError carried by an error reply (code "bad_reply" if the reply itself is malformed)."""
    try:
        msg = _unpack(data, ERROR_SCHEMA)
        code, message = msg["code"], msg["message"]
        if not isinstance(code, str) or not isinstance(message, str):
            raise KeyError
    except (WireError, KeyError):
        return WireError("bad_reply", f"malformed error reply ({len(data)} bytes)")
    return WireError(code, message)


# ---- Zenoh key expressions and encodings ----
# Under a namespace NS: NS/planner/NAME/INSTANCE/{plan,info} (queryables of a planner instance),
# NS/alive/planner/NAME/INSTANCE (its liveliness token), NS/sim/RUN/{scene,target,outcome}
# (what an episode publishes for monitoring).
DEFAULT_NAMESPACE = "p2dbm"
SCENE_ENCODING = "application/msgpack;" + SCENE_SCHEMA
TARGET_ENCODING = "application/msgpack;" + TARGET_SCHEMA
ERROR_ENCODING = "application/msgpack;" + ERROR_SCHEMA
INFO_ENCODING = "application/json"
OUTCOME_ENCODING = "application/json"
SIM_KINDS = ("scene", "target", "outcome")
_CHUNK = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def check_chunk(value: str, what: str) -> str:
    """`value` if it is a safe key chunk ([A-Za-z0-9_.-], 1-64 characters), else ValueError."""
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} must be 1-64 characters of letters, digits, '_', '.', '-'")
    return value


def check_namespace(ns: str) -> str:
    """A namespace is one or more safe chunks joined by '/', e.g. "p2dbm" or "ci/job42"."""
    if not isinstance(ns, str) or not ns or any(not _CHUNK.match(c) for c in ns.split("/")):
        raise ValueError(f"namespace {ns!r} must be '/'-separated chunks of letters, digits, '_', '.', '-'")
    return ns


def key_chunk(value: str) -> str:
    """`value` made into a safe key chunk (for run ids, which are not ours to restrict)."""
    out = re.sub(r"[^A-Za-z0-9_.-]", "_", value)[:64]
    return out or "_"


def plan_key(ns: str, name: str, instance: str) -> str:
    """Queryable: request = Scene (SCENE_ENCODING), reply = Target or an error reply."""
    return f"{ns}/planner/{name}/{instance}/plan"


def info_key(ns: str, name: str, instance: str) -> str:
    """Queryable: reply = JSON (INFO_ENCODING) describing the planner instance."""
    return f"{ns}/planner/{name}/{instance}/info"


def alive_key(ns: str, name: str, instance: str) -> str:
    """Liveliness token of one planner instance: discovery and failure detection."""
    return f"{ns}/alive/planner/{name}/{instance}"


def alive_pattern(ns: str, name: str | None = None) -> str:
    return f"{ns}/alive/planner/{name or '*'}/*"


def parse_alive_key(ns: str, key: str) -> tuple[str, str] | None:
    """(name, instance) of a liveliness key under `ns`, or None if it is not one."""
    prefix = f"{ns}/alive/planner/"
    if not key.startswith(prefix):
        return None
    parts = key[len(prefix):].split("/")
    return (parts[0], parts[1]) if len(parts) == 2 else None


def user_key(ns: str, name: str, user: str) -> str:
    """Liveliness token of one client of planner `name` (a run, or the process that spawned a
    planner): a service started with `--exit-when-unused` serves while any such token is alive."""
    return f"{ns}/alive/user/{name}/{user}"


def user_pattern(ns: str, name: str) -> str:
    return f"{ns}/alive/user/{name}/*"


def sim_key(ns: str, run_id: str, kind: str) -> str:
    """Published for monitoring: kind in SIM_KINDS (scene, target: msgpack; outcome: JSON)."""
    if kind not in SIM_KINDS:
        raise ValueError(f"sim kind {kind!r} not in {SIM_KINDS}")
    return f"{ns}/sim/{key_chunk(run_id)}/{kind}"


def sim_pattern(ns: str, run_id: str = "*", kind: str = "*") -> str:
    return f"{ns}/sim/{run_id}/{kind}"
