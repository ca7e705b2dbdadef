"""Shared by the Zenoh tests: tiny test planners, a malformed-scene generator, process helpers.

Run as a script it is `p2dbm` with the test planners registered, so a test can start
`python tests/support.py serve --planner echo ...` as a real separate process.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import msgpack
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner_service import planners, wire  # noqa: E402
from planner_service.planners.base import Planner  # noqa: E402
from tests.synthetic import synthetic_scene  # noqa: E402


class Echo(Planner):
    """Deterministic: x = 1 + seq/100, speed = the ego's speed + 1; optional delay and hang.
    ECHO_LOG=FILE appends each planned seq to FILE (a test waits for ticks, not for a clock)."""

    name = "echo"

    def __init__(self, delay_s: float = 0.0, hang_after: int = -1, crash_at: int = -1):
        self.delay_s = float(os.environ.get("ECHO_DELAY_S", delay_s))
        self.hang_after = int(os.environ.get("ECHO_HANG_AFTER", hang_after))
        self.crash_at = int(os.environ.get("ECHO_CRASH_AT", crash_at))
        self.log = os.environ.get("ECHO_LOG")
        self.calls = 0

    def plan(self, scene: wire.Scene) -> wire.Target:
        self.calls += 1
        if scene.seq == self.crash_at:
            raise RuntimeError("crash requested")
        if 0 <= self.hang_after < self.calls:
            time.sleep(3600)
        if self.delay_s:
            time.sleep(self.delay_s)
        if self.log:
            with open(self.log, "a") as f:
                f.write(f"{scene.seq}\n")
        return echo_target(scene)


def echo_target(scene: wire.Scene) -> wire.Target:
    return wire.Target(scene.run_id, scene.seq, 1.0 + scene.seq / 100, 0.0, 0.0, scene.ego_speed_mps + 1.0,
                       mode=0, mode_values=np.array([1.0, 2.0], np.float32))


class FixedTarget:
    """Answers every scene with the same target (ego frame): a driver whose outcome is known."""

    def __init__(self, x_m: float, y_m: float, yaw_rad: float, speed_mps: float, name: str = "fixed"):
        self.name, self.target = name, (x_m, y_m, yaw_rad, speed_mps)

    def reset(self, run_id: str, seed: int) -> None:
        pass

    def plan(self, scene: wire.Scene) -> wire.Target:
        return wire.Target(scene.run_id, scene.seq, *self.target)


def register_test_planners() -> None:
    if "echo" not in planners._FACTORIES:
        planners.register("echo")(Echo)


# ---- malformed requests -----------------------------------------------------------------
def _scene_dict(seq: int = 0) -> dict:
    return msgpack.unpackb(wire.encode_scene(synthetic_scene(seq=seq, vehicles=5, road=40)), raw=False)


def _arr(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a)
    return {"__nd__": True, "dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def malformed_requests(n: int, seed: int = 0) -> Iterator[tuple[str, bytes]]:
    """(kind, payload) pairs, each of which breaks the scene/1 contract in one way."""
    rng = np.random.default_rng(seed)
    base = _scene_dict()
    good = msgpack.packb(base, use_bin_type=True)
    array_fields = [k for k, v in base.items() if isinstance(v, dict)]
    required = [f.name for f in wire.dataclasses.fields(wire.Scene)
                if f.default is wire.dataclasses.MISSING and f.default_factory is wire.dataclasses.MISSING]

    def mutated(fn) -> bytes:
        d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
        fn(d)
        return msgpack.packb(d, use_bin_type=True)

    kinds = []
    kinds.append(("random_bytes", lambda: rng.bytes(int(rng.integers(0, 2000)))))
    kinds.append(("truncated", lambda: good[: int(rng.integers(1, len(good) - 1))]))
    kinds.append(("not_a_map", lambda: msgpack.packb([1, 2, 3])))
    kinds.append(("wrong_schema", lambda: mutated(lambda d: d.update(schema=str(rng.choice(["scene/2", "scene/0", "target/1", "", 7]))))))
    kinds.append(("no_schema", lambda: mutated(lambda d: d.pop("schema"))))
    kinds.append(("missing_field", lambda: mutated(lambda d: d.pop(str(rng.choice(required))))))

    def wrong_dtype(d: dict) -> None:
        k = str(rng.choice(array_fields))
        d[k]["dtype"] = str(rng.choice(["<f2", "|O", "<U4", ">f4", "<i2", "|V8", "<c8"]))

    kinds.append(("wrong_dtype", lambda: mutated(wrong_dtype)))

    def cast_dtype(d: dict) -> None:  # a self-consistent array of an allowed but wrong dtype
        k = str(rng.choice(array_fields))
        a = np.frombuffer(d[k]["data"], np.dtype(d[k]["dtype"])).reshape(d[k]["shape"])
        other = {"f": np.int32, "b": np.float32, "i": np.float64}[a.dtype.kind]
        if k in ("goal", "ego_world"):
            other = np.int64
        d[k] = _arr(a.astype(other))

    kinds.append(("cast_dtype", lambda: mutated(cast_dtype)))

    def wrong_shape(d: dict) -> None:
        k = str(rng.choice(array_fields))
        a = np.frombuffer(d[k]["data"], np.dtype(d[k]["dtype"])).reshape(d[k]["shape"])
        choice = int(rng.integers(4))
        if choice == 0:
            d[k]["shape"] = d[k]["shape"] + [2]  # data length no longer matches
        elif choice == 1:
            d[k] = _arr(a.reshape(-1)[: max(0, a.size - 1)])  # consistent, wrong rank/length
        elif choice == 2:
            d[k]["shape"] = [-1] + d[k]["shape"][1:]
        else:
            d[k]["shape"] = "3x4"

    kinds.append(("wrong_shape", lambda: mutated(wrong_shape)))

    def not_finite(d: dict) -> None:
        k = str(rng.choice([f for f in array_fields if d[f]["dtype"] in ("<f4", "<f8")]))
        a = np.frombuffer(d[k]["data"], np.dtype(d[k]["dtype"])).reshape(d[k]["shape"]).copy()
        a.reshape(-1)[int(rng.integers(a.size))] = rng.choice([np.nan, np.inf, -np.inf])
        d[k] = _arr(a)

    kinds.append(("not_finite", lambda: mutated(not_finite)))
    kinds.append(("nan_scalar", lambda: mutated(lambda d: d.update(t_s=float(rng.choice([np.nan, np.inf]))))))

    def oversized(d: dict) -> None:
        block, cap = [("vehicles", 100), ("road", 1024), ("lights", 10), ("route", 50)][int(rng.integers(4))]
        cols = len(wire.BLOCKS[block][0])
        rows = cap + int(rng.integers(1, 50))
        d[block] = _arr(np.zeros((rows, cols), np.float32))
        d[block + "_mask"] = _arr(np.ones(rows, bool))
        if block == "vehicles":
            d["vehicle_ids"] = _arr(np.zeros(rows, np.int32))

    kinds.append(("oversized_array", lambda: mutated(oversized)))
    kinds.append(("huge_shape", lambda: mutated(lambda d: d["road"].update(shape=[1 << 20, 1 << 20]))))
    bad_values = {"seq": ["3", 1.5, -1, True], "run_id": [7, None, b"r", "x" * 300], "t_s": ["0", None, [1.0]],
                  "seed": [0.5, "0", False], "dt_s": ["0.1", None, {"a": 1}]}

    def wrong_type(d: dict) -> None:
        k = list(bad_values)[int(rng.integers(len(bad_values)))]
        d[k] = bad_values[k][int(rng.integers(len(bad_values[k])))]

    kinds.append(("wrong_type", lambda: mutated(wrong_type)))
    kinds.append(("bad_dt", lambda: mutated(lambda d: d.update(dt_s=float(rng.choice([0.0, -0.1, 5.0]))))))
    kinds.append(("no_ego", lambda: mutated(lambda d: d.update(vehicles_mask=_arr(np.zeros(len(np.frombuffer(
        d["vehicles_mask"]["data"], bool)), bool))))))
    kinds.append(("not_an_array", lambda: mutated(lambda d: d.update(**{str(rng.choice(array_fields)): [1.0, 2.0]}))))
    for i in range(n):
        kind, fn = kinds[i % len(kinds)]
        yield kind, fn()


# ---- processes and sessions ---------------------------------------------------------------
def open_hub(port: int):
    """A peer session listening on loopback `port`: the test's own hub."""
    from planner_service import transport

    session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
    return session


@contextlib.contextmanager
def serve(port: int, namespace: str, planner: str = "echo", name: str | None = None,
          env: dict | None = None, extra: tuple[str, ...] = ()) -> Iterator[subprocess.Popen]:
    """`p2dbm serve` (with the test planners) as a subprocess, connected to the hub at `port`."""
    cmd = [sys.executable, str(Path(__file__)), "serve", "--planner", planner, "--namespace", namespace,
           "--connect", f"tcp/127.0.0.1:{port}", *(["--name", name] if name else []), *extra]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env=dict(os.environ, **(env or {})), start_new_session=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(5)
        if proc.stdout:
            proc.stdout.close()


def wait_until(cond, timeout_s: float, what: str, poll_s: float = 0.02) -> None:
    """Poll `cond()` until it is true; fail with `what` after a generous `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 5.0) -> float:
    """Send `sig`, wait for the exit; seconds it took."""
    t0 = time.monotonic()
    proc.send_signal(sig)
    proc.wait(timeout_s)
    return time.monotonic() - t0


if __name__ == "__main__":
    register_test_planners()
    from bridge.cli import main

    sys.exit(main())
