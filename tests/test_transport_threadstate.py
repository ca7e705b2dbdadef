"""transport.keep_thread_state: a callback declared with indirect=False runs on one of zenoh's
own threads; once it has called keep_thread_state, its later calls on that thread find the
same Python thread state (here: what a threading.local held from the earlier call)."""
from __future__ import annotations

import threading

import pytest

from fixtures.services import open_hub, wait_until
from planner_service import transport

pytestmark = pytest.mark.integration


def test_a_direct_callback_keeps_its_python_thread_state_between_calls():
    import zenoh

    port = transport.free_port()
    hub = open_hub(port)
    other, _ = transport.open_session(connect=[f"tcp/127.0.0.1:{port}"])
    key = f"t{port}/threadstate"
    local = threading.local()
    seen: list[tuple[int, bool]] = []  # (thread, what an earlier call on this thread left there)

    def on_query(query) -> None:
        transport.keep_thread_state()
        transport.keep_thread_state()  # a second call on the same thread changes nothing
        with query:
            seen.append((threading.get_ident(), getattr(local, "marker", False)))
            local.marker = True
            query.reply(key, b"ok")

    queryable = hub.declare_queryable(key, zenoh.handlers.Callback(on_query, indirect=False), complete=True)
    try:
        def answered() -> bool:
            return any(r.ok is not None for r in other.get(key, timeout=1.0))

        wait_until(answered, 15.0, "the queryable to answer")
        for _ in range(30):
            assert answered()
    finally:
        queryable.undeclare()
        other.close()
        hub.close()
    assert len(seen) >= 31
    assert threading.get_ident() not in {t for t, _ in seen}  # zenoh's threads, not this one
    firsts: set[int] = set()
    for thread, kept in seen:
        assert kept == (thread in firsts), f"thread {thread}: state {'kept' if kept else 'lost'} unexpectedly"
        firsts.add(thread)
