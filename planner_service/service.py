"""The planner service: hosts one registered planner behind a Zenoh queryable.

Pipeline of one request (`_decode`, then `_answer`: pure, no Zenoh):
  1. check the Zenoh encoding names scene/1;
  2. decode and validate the Scene (wire.decode_scene);
  3. find the run's planner: one planner object per run_id, built via the registry and
     `reset(run_id, seed)` on the run's first scene (or when seq goes back to 0);
  4. a repeated request (same run_id, seq and bytes: a retry) gets the cached reply;
  5. plan, echo run_id and seq, validate and encode the Target.
Every failure is an error reply {code, message} (wire.ERROR_CODES), and the service keeps serving.

Zenoh side (`start`/`stop`): the plan queryable's callback runs on zenoh's receive thread. It
decodes and validates the scene (a malformed one is answered there), then hands the request to
one of `workers` threads, which plan and reply (a callback that blocks stalls every other message of the session).
The one exception is a run whose planner has answered each of its last `INLINE_AFTER` scenes
within `INLINE_PLAN_MS`: it is planned on the receive thread, without the hand-off to a worker
(a thread wake-up, the largest cost left between a bare `session.get` and the service's round
trip). One slower answer sends the run back to the workers. The callback keeps a Python thread
state on each zenoh thread it runs on (`transport.keep_thread_state`). The liveliness token is
declared last and withdrawn first.

Lifetime (`exit_when_unused_s`, set for the planners that `p2dbm run` and `p2dbm eval` spawn):
every client of a planner name holds a liveliness token `<ns>/alive/user/<name>/<id>` while
it may send requests (a run from before it looks for a planner until it ends; the process
that spawned the service until it lets go). Such a service stops by itself once no token of
its name has been alive for `exit_when_unused_s` (`UNUSED_GRACE_S` after its start if none
ever came): it outlives every run that uses it, whoever started it, and it never outlives
them all for long, even when the process that spawned it was killed.
"""
from __future__ import annotations

import collections
import json
import os
import queue
import socket
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import zenoh

from planner_service import planners, transport, wire
from planner_service.planners.base import file_sha256

INLINE_PLAN_MS = 2.0
"""A planner answer (plan, encode and check of the Target) within this many ms counts as fast."""
INLINE_AFTER = 32
"""After this many fast answers in a row, a run's next scenes are planned on zenoh's receive
thread (see the module docstring); a planner that is slow once in more than this many calls
(e.g. one that replans every 50th scene) may hold that thread for one plan."""
UNUSED_GRACE_S = 10.0
"""With exit_when_unused_s: how long a service that has not yet seen a user waits for one."""


@dataclass
class _Run:
    planner: Any
    lock: threading.Lock = field(default_factory=threading.Lock)
    last_seq: int = -1
    last_payload: bytes = b""   # compared only when a seq repeats (a retry or a restart at 0)
    last_reply: tuple[bool, bytes] | None = None
    fast: int = 0               # answers in a row within INLINE_PLAN_MS


class PlannerService:
    """Serve planner `planner` (a registry name) as `<ns>/planner/<name>/<instance>/...`."""

    def __init__(self, planner: str, name: str | None = None, namespace: str = wire.DEFAULT_NAMESPACE,
                 checkpoint: str | None = None, workers: int = 2, max_runs: int = 64,
                 planner_kw: dict[str, Any] | None = None,
                 queue_size: int = 64, instance: str | None = None, exit_when_unused_s: float | None = None):
        self.planner_name = planner
        self.name = wire.check_chunk(name or planner, "planner name")
        self.namespace = wire.check_namespace(namespace)
        self.instance = wire.check_chunk(instance or uuid.uuid4().hex[:8], "instance")
        self.kwargs: dict[str, Any] = dict(planner_kw or {}, **({"checkpoint": checkpoint} if checkpoint else {}))
        self.checkpoint = checkpoint
        self.workers, self.max_runs = max(1, workers), max_runs
        self.plan_key = wire.plan_key(self.namespace, self.name, self.instance)
        self.info_key = wire.info_key(self.namespace, self.name, self.instance)
        self._prototype = planners.make(planner, **self.kwargs)  # fails early on a bad name/checkpoint
        self._checkpoint_sha = file_sha256(checkpoint) if checkpoint else None
        self._runs: collections.OrderedDict[str, _Run] = collections.OrderedDict()
        self._runs_lock = threading.Lock()
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._threads: list[threading.Thread] = []
        self._entities: list[Any] = []
        self._token: Any = None
        # the reply's key and encoding as zenoh objects, parsed once in start() (str until then)
        self._reply_key: Any = self.plan_key
        self._reply_encoding: Any = wire.TARGET_ENCODING
        self._scene_encoding: Any = wire.SCENE_ENCODING
        # requests, errors, inline: counted on zenoh's receive thread and on the workers, so only
        # through `_count` (`+=` on a Counter reads, then writes: two threads can lose a count)
        self.counts = collections.Counter()
        self._counts_lock = threading.Lock()
        self.started_unix = time.time()
        self.exit_when_unused_s = exit_when_unused_s
        self._users: set[str] = set()
        self._unused_since = time.monotonic()
        self._seen_user = False

    # ---- the pure part -------------------------------------------------------------
    def _count(self, key: str) -> None:
        """counts[key] += 1, under the counts' lock."""
        with self._counts_lock:
            self.counts[key] += 1

    def info(self) -> dict[str, Any]:
        cfg = self._prototype.info()
        with self._counts_lock:
            counts = self.counts.copy()
        return {
            "planner": self.planner_name, "name": self.name, "instance": self.instance,
            "namespace": self.namespace, "model": cfg.get("model", self.planner_name),
            "checkpoint": self.checkpoint, "checkpoint_sha256": self._checkpoint_sha,
            "planner_kw": {k: v for k, v in self.kwargs.items() if k != "checkpoint"},
            "schemas": {"request": wire.SCENE_SCHEMA, "reply": wire.TARGET_SCHEMA, "error": wire.ERROR_SCHEMA},
            "config": cfg, "workers": self.workers, "host": socket.gethostname(), "pid": os.getpid(),
            "started_unix": round(self.started_unix, 3), "runs": len(self._runs),
            "exit_when_unused_s": self.exit_when_unused_s, "users": len(self._users),
            "requests": counts["requests"], "errors": counts["errors"], "answered_inline": counts["inline"],
        }

    @staticmethod
    def _decode(payload: bytes | None, encoding: str) -> wire.Scene | tuple[bool, bytes]:
        """The request's Scene, or the error reply to send instead."""
        if encoding != wire.SCENE_ENCODING:
            return False, wire.encode_error("bad_encoding", f"encoding {encoding!r:.80}, expected {wire.SCENE_ENCODING!r}")
        if payload is None:
            return False, wire.encode_error("bad_payload", "empty request")
        try:
            return wire.decode_scene(payload)
        except wire.WireError as e:
            return False, wire.encode_error(e.code, e.message)

    def _answer(self, scene: wire.Scene, payload: bytes) -> tuple[bool, bytes]:
        """Steps 3-5 of the pipeline for a decoded scene."""
        try:
            run = self._run_for(scene, payload)
        except Exception as e:
            return False, wire.encode_error("planner_error", f"building planner {self.planner_name!r}: {e}", scene.seq)
        with run.lock:
            return self._answer_locked(run, scene, payload)

    def _answer_locked(self, run: _Run, scene: wire.Scene, payload: bytes) -> tuple[bool, bytes]:
        if run.last_seq == scene.seq and run.last_reply is not None and run.last_payload == payload:
            return run.last_reply
        t0 = time.perf_counter()
        reply = self._plan(run.planner, scene)
        run.fast = run.fast + 1 if (time.perf_counter() - t0) * 1e3 <= INLINE_PLAN_MS else 0
        run.last_seq, run.last_payload, run.last_reply = scene.seq, payload, reply
        return reply

    def _existing_run(self, scene: wire.Scene, payload: bytes) -> _Run | None:
        """The run's planner if it needs no new one (see _run_for), else None."""
        with self._runs_lock:
            run = self._runs.get(scene.run_id)
            restart = scene.seq == 0 and run is not None and (run.last_seq != 0 or run.last_payload != payload)
            if run is not None and not restart:
                self._runs.move_to_end(scene.run_id)
                return run
        return None

    def _run_for(self, scene: wire.Scene, payload: bytes) -> _Run:
        """The run's planner; a fresh one for a new run_id, or when a run restarts at seq 0."""
        run = self._existing_run(scene, payload)
        if run is not None:
            return run
        planner = planners.make(self.planner_name, **self.kwargs)
        planner.reset(scene.run_id, scene.seed)
        run = _Run(planner)
        with self._runs_lock:
            self._runs[scene.run_id] = run
            while len(self._runs) > self.max_runs:
                self._runs.popitem(last=False)
        return run

    def _plan(self, planner: Any, scene: wire.Scene) -> tuple[bool, bytes]:
        t0 = time.perf_counter()
        try:
            target = planner.plan(scene)
        except Exception as e:
            return False, wire.encode_error("planner_error", f"{type(e).__name__}: {e}", scene.seq)
        if not isinstance(target, wire.Target):
            return False, wire.encode_error("planner_error", f"plan() returned {type(target).__name__}, not Target", scene.seq)
        target.run_id, target.seq = scene.run_id, scene.seq
        if not target.compute_ms:
            target.compute_ms = (time.perf_counter() - t0) * 1e3
        try:
            body = wire.encode_target(target)
            wire.check_encoded_target(target, body)  # never send what a client would reject
        except (wire.WireError, TypeError, ValueError) as e:
            return False, wire.encode_error("planner_error", f"invalid Target: {e}", scene.seq)
        return True, body

    # ---- the Zenoh part ------------------------------------------------------------
    def start(self, session: Any) -> None:
        self._reply_key = zenoh.KeyExpr(self.plan_key)
        self._reply_encoding = zenoh.Encoding(wire.TARGET_ENCODING)
        self._scene_encoding = zenoh.Encoding(wire.SCENE_ENCODING)
        self._entities.append(session.declare_queryable(self.info_key, self._on_info, complete=True))
        # the plan callback only enqueues (never blocks), so it runs on zenoh's own receive
        # thread: one Python thread hand-off per request instead of two
        direct = zenoh.handlers.Callback(self._on_plan, indirect=False)
        self._entities.append(session.declare_queryable(self.plan_key, direct, complete=True))
        for i in range(self.workers):
            t = threading.Thread(target=self._work, name=f"plan-worker-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        if self.exit_when_unused_s is not None:
            self._unused_since = time.monotonic()
            self._entities.append(session.liveliness().declare_subscriber(
                wire.user_pattern(self.namespace, self.name), self._on_user, history=True))
        # announce only once the queryables answer
        self._token = session.liveliness().declare_token(wire.alive_key(self.namespace, self.name, self.instance))

    def _on_user(self, sample: Any) -> None:  # zenoh callback thread: Python state only
        user = str(sample.key_expr).rpartition("/")[2]
        with self._counts_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._users.add(user)
                self._seen_user = True
            else:
                self._users.discard(user)
                if not self._users:
                    self._unused_since = time.monotonic()

    def unused(self) -> bool:
        """With exit_when_unused_s: no client of this name has held a token for that long
        (UNUSED_GRACE_S at the start); always False without it."""
        if self.exit_when_unused_s is None:
            return False
        with self._counts_lock:
            if self._users:
                return False
            grace = self.exit_when_unused_s if self._seen_user else max(self.exit_when_unused_s, UNUSED_GRACE_S)
            return time.monotonic() - self._unused_since >= grace

    def stop(self, join_s: float = 0.5) -> None:
        """Withdraw the token, stop the workers, undeclare; the caller closes the session."""
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        for _ in self._threads:
            try:
                self._queue.put(None, timeout=0.1)
            except queue.Full:
                break
        deadline = time.monotonic() + join_s
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        for e in self._entities:
            try:
                e.undeclare()
            except Exception:
                pass
        self._entities.clear()

    def _on_info(self, query: Any) -> None:
        try:
            query.reply(self.info_key, json.dumps(self.info()), encoding=wire.INFO_ENCODING)
        except Exception as e:
            print(f"p2dbm serve: info reply failed: {e}", file=sys.stderr)

    def _on_plan(self, query: Any) -> None:
        """zenoh's receive thread: decode, then answer at once (a malformed scene, or a run of a
        fast planner whose lock is free and nothing is queued) or hand over to a worker."""
        transport.keep_thread_state()  # no Python thread state built and torn down per request
        try:
            zpayload = query.payload
            payload = zpayload.to_bytes() if zpayload is not None else None
            encoding = query.encoding
            # the usual request: an Encoding equal to scene/1's (equal objects print the same);
            # any other is compared as text, as before
            encoding = wire.SCENE_ENCODING if encoding == self._scene_encoding else (
                str(encoding) if encoding is not None else "")
            self._count("requests")
            scene = self._decode(payload, encoding)
            if not isinstance(scene, wire.Scene):
                self._respond(query, *scene)  # type: ignore[misc]
                return
            if self._queue.empty():
                run = self._existing_run(scene, payload)  # type: ignore[arg-type]
                if run is not None and run.fast >= INLINE_AFTER and run.lock.acquire(blocking=False):
                    try:
                        reply = self._answer_locked(run, scene, payload)  # type: ignore[arg-type]
                    finally:
                        run.lock.release()
                    self._count("inline")
                    self._respond(query, *reply)
                    return
            self._queue.put_nowait((query, scene, payload))
        except queue.Full:
            self._respond(query, False, wire.encode_error("overloaded", f"{self._queue.maxsize} requests queued"))
        except Exception as e:  # a bug here must still produce a reply
            self._respond(query, False, wire.encode_error("planner_error", f"internal: {type(e).__name__}: {e}"))

    def _respond(self, query: Any, ok: bool, body: bytes) -> None:
        """Send the reply and finalize the query (the client stops waiting); count an error."""
        if not ok:
            self._count("errors")
        try:
            with query:
                if ok:  # express: not held back for batching
                    query.reply(self._reply_key, body, encoding=self._reply_encoding, express=True)
                else:
                    query.reply_err(body, encoding=wire.ERROR_ENCODING)
        except Exception as e:  # e.g. the client gave up; keep serving
            print(f"p2dbm serve: reply failed: {type(e).__name__}: {e}", file=sys.stderr)

    def _work(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            self._do(job)

    def _do(self, job: tuple[Any, wire.Scene, bytes]) -> None:
        """One queued request, on a worker thread."""
        query, scene, payload = job
        try:
            ok, body = self._answer(scene, payload)
        except Exception as e:  # a bug here must still produce a reply
            ok, body = False, wire.encode_error("planner_error", f"internal: {type(e).__name__}: {e}")
        self._respond(query, ok, body)
