"""The service's plan callback (zenoh's receive thread) without a network: what it answers at
once and what it hands to a worker; the targets are the same either way."""
from __future__ import annotations

import collections
import threading
import time

import numpy as np
import pytest

from fixtures.scenes import synthetic_scene
from fixtures.services import echo_target, register_test_planners
from planner_service import service as service_mod
from planner_service import wire


class FakeQuery:
    """What the callback uses of a zenoh Query."""

    class _Payload:
        def __init__(self, b: bytes):
            self.b = b

        def to_bytes(self) -> bytes:
            return self.b

    def __init__(self, payload: bytes, encoding: str = wire.SCENE_ENCODING):
        self.payload, self.encoding = self._Payload(payload), encoding
        self.replies: list[tuple[bool, bytes]] = []
        self.finalized = False

    def reply(self, key, body, encoding=None, express=None):
        assert encoding == wire.TARGET_ENCODING
        self.replies.append((True, body))

    def reply_err(self, body, encoding=None):
        assert encoding == wire.ERROR_ENCODING
        self.replies.append((False, body))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.finalized = True


@pytest.fixture
def svc(monkeypatch):
    register_test_planners()
    monkeypatch.setattr(service_mod, "INLINE_PLAN_MS", 1e6)  # every answer counts as fast here
    return service_mod.PlannerService("echo", queue_size=4)


def _drain(svc) -> None:
    """Run the queued requests as a worker would."""
    while not svc._queue.empty():
        svc._do(svc._queue.get_nowait())


def _ask(svc, seq: int, run_id: str = "r") -> tuple[FakeQuery, bool]:
    """(query, answered inside the callback)."""
    scene = synthetic_scene(run_id, seq=seq, vehicles=5, road=20)
    q = FakeQuery(wire.encode_scene(scene))
    svc._on_plan(q)
    inline = bool(q.replies)
    _drain(svc)
    assert q.finalized and len(q.replies) == 1
    ok, body = q.replies[0]
    assert ok
    t, want = wire.decode_target(body), echo_target(scene)
    assert (t.run_id, t.seq, t.x_m, t.speed_mps) == (want.run_id, want.seq, want.x_m, want.speed_mps)
    np.testing.assert_array_equal(t.mode_values, want.mode_values)
    return q, inline


def test_a_run_is_answered_inline_only_after_a_streak_of_fast_answers(svc):
    inline = [_ask(svc, seq)[1] for seq in range(service_mod.INLINE_AFTER + 5)]
    assert inline == [False] * service_mod.INLINE_AFTER + [True] * 5
    assert svc.info()["answered_inline"] == 5 and svc.info()["requests"] == service_mod.INLINE_AFTER + 5
    assert not _ask(svc, 0, run_id="other")[1]  # a new run builds its planner in a worker


def test_one_slow_answer_sends_the_run_back_to_the_workers(svc, monkeypatch):
    for seq in range(service_mod.INLINE_AFTER):
        _ask(svc, seq)
    monkeypatch.setattr(service_mod, "INLINE_PLAN_MS", -1.0)  # now every answer is slow
    assert _ask(svc, 100)[1]  # this one still ran inline, and was slow
    assert not _ask(svc, 101)[1]
    monkeypatch.setattr(service_mod, "INLINE_PLAN_MS", 1e6)
    assert [_ask(svc, 200 + i)[1] for i in range(service_mod.INLINE_AFTER + 1)][-1]


def test_busy_run_or_queued_requests_are_not_overtaken(svc):
    for seq in range(service_mod.INLINE_AFTER):
        _ask(svc, seq)
    run = svc._runs["r"]
    with run.lock:  # a worker is planning this run
        q = FakeQuery(wire.encode_scene(synthetic_scene("r", seq=50, vehicles=5, road=20)))
        svc._on_plan(q)
        assert not q.replies
    _drain(svc)
    assert q.replies[0][0]
    first = FakeQuery(wire.encode_scene(synthetic_scene("other", seq=0, vehicles=5, road=20)))
    svc._on_plan(first)  # queued: a new run
    second = FakeQuery(wire.encode_scene(synthetic_scene("r", seq=51, vehicles=5, road=20)))
    svc._on_plan(second)
    assert not first.replies and not second.replies  # FIFO behind the queued one
    _drain(svc)
    assert first.replies[0][0] and second.replies[0][0]


def test_malformed_and_overload_are_answered_in_the_callback(svc):
    q = FakeQuery(b"\xc1junk")
    svc._on_plan(q)
    assert q.finalized and not q.replies[0][0] and wire.decode_error(q.replies[0][1]).code == "bad_msgpack"
    q = FakeQuery(wire.encode_scene(synthetic_scene("r", seq=1)), encoding="application/json")
    svc._on_plan(q)
    assert wire.decode_error(q.replies[0][1]).code == "bad_encoding"
    queued = [FakeQuery(wire.encode_scene(synthetic_scene(f"n{i}", seq=0, vehicles=5, road=20))) for i in range(5)]
    for q in queued:
        svc._on_plan(q)
    assert [bool(q.replies) for q in queued] == [False] * 4 + [True]
    assert wire.decode_error(queued[-1].replies[0][1]).code == "overloaded"
    _drain(svc)
    assert all(q.replies[0][0] for q in queued[:4])
    assert svc.info()["errors"] == 3 and svc.info()["requests"] == 7


class _SlowCounter(collections.Counter):
    """A Counter that gives up the GIL between reading a count and writing it back, so that an
    unguarded `+=` from two threads loses counts on every run, not once in a blue moon."""

    def __getitem__(self, key):
        value = super().__getitem__(key)
        time.sleep(0)
        return value


def test_counts_are_exact_when_the_receive_thread_and_a_worker_count_at_once(svc):
    svc.counts = _SlowCounter()
    n, body = 300, wire.encode_error("planner_error", "worker failed")

    def receive_thread():  # a malformed scene: a request and an error, both counted in the callback
        for _ in range(n):
            svc._on_plan(FakeQuery(b"\xc1junk"))

    def worker():  # a worker answering with an error
        for _ in range(n):
            svc._respond(FakeQuery(b""), False, body)

    threads = [threading.Thread(target=receive_thread), threading.Thread(target=worker)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert svc.info()["requests"] == n and svc.info()["errors"] == 2 * n
