"""The bridge's Zenoh client: find planners, ask them for targets, survive their failures.

- `Discovery`: the set of alive planner instances, from liveliness tokens (a killed planner
  disappears within milliseconds, a hung one after the link lease, transport.LEASE_MS).
- `RemotePlanner`: the episode runner's planner object (reset/plan/stats/close). Each scene is
  one query to one instance, sticky per run, with `consolidation=NONE` and a deadline.
  * lockstep (default): wait up to `timeout_s` for every target: the simulation runs at the
    planner's pace and the episode equals the in-process one on the same seed;
  * realtime: wait at most `deadline_s` (one tick); a late target is replaced by the last one
    received (re-labelled with the current seq) and counted in `stats()["deadline_misses"]`;
    at most one request is in flight, so a slow planner never builds a backlog. The first
    target of a run is always waited for (there is nothing to fall back on).
  No reply (the instance died) or a timeout (it hung): fail over to another alive instance of
  the same name; if none is left and the run may spawn, start one of its own (counted as a
  failover and in `respawns`); else raise `PlannerUnavailable` (the episode ends
  `planner_unavailable`). Each run sends its scenes under a run id of its own (the episode's,
  plus a suffix), so two runs of one scenario and seed never share a planner's per-run state.
- `SpawnedPlanner`: `p2dbm serve` as a subprocess (never a fork: a forked zenoh session hangs).

Many runs, one machine: a spawned planner is shared. It joins the topology as a process of
its own (not through its spawner's session) and serves whoever finds it; every run holds a
`UserToken` on the planner name from before it looks for one until it ends, and the spawner
holds one until it lets go. At the end of its run, the spawner stops the planner only if no
other client's token is alive; otherwise it leaves it, and the planner stops by itself once
the last token of its name is gone (`p2dbm serve --exit-when-unused`, planner_service.service).
So no run loses its planner because another run ended, and no spawned planner outlives its
users for long, even if its spawner was killed.
"""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import functools
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import zenoh

from planner_service import planners, transport, wire
from planner_service.arguments import float_in
from planner_service.planners.base import PlannerUnavailable, file_sha256


class PlannerError(RuntimeError):
    """The planner rejected the scene or sent a malformed target: a bug or a version mismatch."""


SPAWNED_UNUSED_S = 2.0
"""A spawned planner stops this long after the last client of its name let go."""
MAX_RESPAWNS = 2
"""A run starts at most this many planners of its own when every instance of its name is gone."""


class UserToken:
    """A liveliness token saying "a client of planner `name` is here" (see the module docstring)."""

    def __init__(self, session: Any, namespace: str, name: str):
        self.id = uuid.uuid4().hex[:12]
        self._token = session.liveliness().declare_token(wire.user_key(namespace, name, self.id))

    def close(self) -> None:
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:  # noqa: BLE001 (the session is already closed: the token went with it)
                pass
            self._token = None


def users(session: Any, namespace: str, name: str, timeout_s: float = 1.0) -> set[str]:
    """The ids of the clients of planner `name` alive now (their UserTokens)."""
    out = set()
    for r in session.liveliness().get(wire.user_pattern(namespace, name), timeout=timeout_s):
        if r.ok is not None:
            out.add(str(r.ok.key_expr).rpartition("/")[2])
    return out


class Discovery:
    """Alive planner instances under a namespace, kept current by a liveliness subscriber."""

    def __init__(self, session: Any, namespace: str):
        self.namespace = namespace
        self._alive: set[tuple[str, str]] = set()
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._sub = session.liveliness().declare_subscriber(
            wire.alive_pattern(namespace), self._on_sample, history=True)

    def _on_sample(self, sample: Any) -> None:  # zenoh callback thread: Python state only
        key = wire.parse_alive_key(self.namespace, str(sample.key_expr))
        if key is None:
            return
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(key)
            else:
                self._alive.discard(key)
            self._changed.notify_all()

    def alive(self) -> list[tuple[str, str]]:
        with self._lock:
            return sorted(self._alive)

    def instances(self, name: str) -> list[str]:
        with self._lock:
            return sorted(i for n, i in self._alive if n == name)

    def wait_for(self, name: str, timeout_s: float) -> list[str]:
        """Instances of `name`, waiting up to timeout_s for the first one."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                found = sorted(i for n, i in self._alive if n == name)
                left = deadline - time.monotonic()
                if found or left <= 0:
                    return found
                self._changed.wait(left)

    def settle(self, session: Any, endpoints: Any, timeout_s: float = 1.5, until_found: bool = False) -> None:
        """Wait until the links to the processes already listening are up and their tokens
        are in (a liveliness query answered by every linked peer), so that an empty answer
        means nobody is there, not "not connected yet". until_found: while nobody is found,
        probe and ask again until timeout_s (a survivor that is taking over a dead process's
        listening slot is unreachable for a moment: a listing then would show nobody)."""
        deadline = time.monotonic() + timeout_s
        while True:
            transport.wait_connected(session, endpoints, max(0.0, deadline - time.monotonic()))
            for r in session.liveliness().get(wire.alive_pattern(self.namespace), timeout=1.0):
                key = wire.parse_alive_key(self.namespace, str(r.ok.key_expr)) if r.ok is not None else None
                if key is not None and (r.ok.kind == zenoh.SampleKind.PUT):
                    with self._changed:
                        self._alive.add(key)
                        self._changed.notify_all()
            if not until_found or self.alive() or time.monotonic() >= deadline:
                return
            time.sleep(0.05)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


def query_info(session: Any, namespace: str, name: str, instance: str, timeout_s: float = 1.0) -> dict | None:
    """The JSON info of one instance, or None if it does not answer."""
    for r in session.get(wire.info_key(namespace, name, instance), timeout=timeout_s,
                         consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is not None:
            try:
                return json.loads(r.ok.payload.to_string())
            except ValueError:
                return None
    return None


class _Gone(Exception):
    """This instance did not answer (no reply or timeout): try another one."""


class RemotePlanner:
    """A planner over Zenoh with a deadline and failover; see the module docstring.

    first_timeout_s: the wait for an instance's first target of a run (it builds the run's
    planner, a learned one may still be warming up); later targets wait timeout_s."""

    def __init__(self, session: Any, discovery: Discovery, name: str, namespace: str,
                 timeout_s: float = 10.0, realtime: bool = False, deadline_s: float = 0.1,
                 spawned: "SpawnedPlanner | None" = None, first_timeout_s: float | None = None,
                 respawn: "Callable[[], SpawnedPlanner] | None" = None, user: UserToken | None = None):
        self.session, self.discovery = session, discovery
        self.name, self.namespace = name, namespace
        self.timeout_s, self.realtime, self.deadline_s = timeout_s, realtime, deadline_s
        self.first_timeout_s = max(timeout_s, first_timeout_s if first_timeout_s is not None else timeout_s)
        self.spawned: list[SpawnedPlanner] = [spawned] if spawned is not None else []
        self._respawn, self._user = respawn, user
        self._suffix = uuid.uuid4().hex[:8]
        self.run_id, self.seed, self.wire_run_id = "", 0, ""
        self._current: str | None = None
        self._answered: set[str] = set()
        self._failed: set[str] = set()
        self._rtts_ms: list[float] = []
        self._request_ms_max = 0.0
        self._counts = {"requests": 0, "failovers": 0, "respawns": 0, "deadline_misses": 0, "late_replies": 0}
        self._used: list[str] = []
        self._infos: dict[str, dict] = {}
        self._pool = cf.ThreadPoolExecutor(1, thread_name_prefix="plan-request") if realtime else None
        self._pending: cf.Future | None = None
        self._last: wire.Target | None = None

    def reset(self, run_id: str, seed: int) -> None:
        self.run_id, self.seed = run_id, seed
        self.wire_run_id = f"{run_id}~{self._suffix}"  # this run's own, on the planner's side
        self._last, self._pending = None, None
        self._answered.clear()

    # ---- one request ---------------------------------------------------------------
    def _pick(self) -> str:
        alive = [i for i in self.discovery.instances(self.name) if i not in self._failed]
        if self._current in alive:
            return self._current  # type: ignore[return-value]
        if not alive and self._respawn is not None and self._counts["respawns"] < MAX_RESPAWNS:
            self._counts["respawns"] += 1  # every instance of the name is gone: start one of our own
            self.spawned.append(self._respawn())
            alive = [i for i in self.discovery.instances(self.name) if i not in self._failed]
        if not alive:
            seen = ", ".join(f"{n}/{i}" for n, i in self.discovery.alive()
                             if (n, i) not in {(self.name, f) for f in self._failed}) or "none"
            gone = f"; unresponsive: {', '.join(sorted(self._failed))}" if self._failed else ""
            raise PlannerUnavailable(f"no alive planner {self.name!r} in namespace {self.namespace!r} "
                                     f"(alive: {seen}{gone})")
        if self._current is not None:
            self._counts["failovers"] += 1
        self._current = alive[sum(map(ord, self.run_id)) % len(alive)]  # spread runs, stable per run
        self._used.append(self._current)
        return self._current

    def _call(self, instance: str, payload: bytes, seq: int, run_id: str) -> wire.Target:
        timeout_s = self.timeout_s if instance in self._answered else self.first_timeout_s
        t0 = time.perf_counter()
        replies = self.session.get(
            wire.plan_key(self.namespace, self.name, instance), payload=payload,
            encoding=wire.SCENE_ENCODING, timeout=timeout_s, express=True,
            consolidation=zenoh.ConsolidationMode.NONE, priority=zenoh.Priority.INTERACTIVE_HIGH)
        for r in replies:
            ok = r.ok  # each access builds a new Sample
            if ok is not None:
                try:
                    target = wire.decode_target(ok.payload.to_bytes())
                except wire.WireError as e:
                    raise PlannerError(f"planner {self.name}/{instance} sent a malformed target: {e}") from None
                if target.seq != seq or target.run_id != run_id:
                    raise PlannerError(f"planner {self.name}/{instance} answered seq {target.seq} of "
                                       f"{target.run_id!r}, expected seq {seq} of {run_id!r}")
                self._rtts_ms.append((time.perf_counter() - t0) * 1e3)
                self._answered.add(instance)
                return target
            if str(r.err.encoding) == wire.ERROR_ENCODING:
                err = wire.decode_error(r.err.payload.to_bytes())
                if err.code == "overloaded":
                    raise _Gone(f"{instance} overloaded")
                raise PlannerError(f"planner {self.name}/{instance} rejected seq {seq}: {err}")
            raise _Gone(f"{instance}: {r.err.payload.to_string()} after {timeout_s:g} s")
        raise _Gone(f"{instance}: no reply (it stopped serving)")

    def _request(self, payload: bytes, seq: int, run_id: str) -> wire.Target:
        """One target, failing over across alive instances; PlannerUnavailable when none is left."""
        t0 = time.perf_counter()
        try:
            while True:
                instance = self._pick()
                try:
                    return self._call(instance, payload, seq, run_id)
                except _Gone:
                    self._failed.add(instance)
        finally:  # the longest wait for one target, failovers included (wall time)
            self._request_ms_max = max(self._request_ms_max, (time.perf_counter() - t0) * 1e3)

    # ---- the Planner interface -----------------------------------------------------
    def plan(self, scene: wire.Scene) -> wire.Target:
        self._counts["requests"] += 1
        run_id = self.wire_run_id or scene.run_id
        payload = wire.encode_scene(dataclasses.replace(scene, run_id=run_id) if run_id != scene.run_id else scene)
        if not self.realtime:
            target = self._request(payload, scene.seq, run_id)
        else:
            target = self._plan_realtime(scene, payload, run_id)
        return target if target.run_id == scene.run_id else dataclasses.replace(target, run_id=scene.run_id)

    def _plan_realtime(self, scene: wire.Scene, payload: bytes, run_id: str) -> wire.Target:
        pending = self._pending
        if pending is not None and pending.done():
            self._pending = None
            self._last = pending.result()  # raises PlannerUnavailable / PlannerError of that request
            self._counts["late_replies"] += 1
        if self._pending is None:
            self._pending = self._pool.submit(self._request, payload, scene.seq, run_id)  # type: ignore[union-attr]
        if self._last is None:  # the first target of a run: wait for it (bounded by the get timeouts)
            target = self._pending.result()
        else:
            try:
                target = self._pending.result(timeout=self.deadline_s)
            except cf.TimeoutError:
                self._counts["deadline_misses"] += 1
                return dataclasses.replace(self._last, run_id=scene.run_id, seq=scene.seq)
        self._pending = None
        self._last = target
        if target.seq != scene.seq:  # the answer to an earlier scene, which had missed its tick
            self._counts["deadline_misses"] += 1
            self._counts["late_replies"] += 1
            return dataclasses.replace(target, run_id=scene.run_id, seq=scene.seq)
        return target

    def _info_of(self, instance: str) -> dict[str, Any]:
        if instance not in self._infos:
            info = query_info(self.session, self.namespace, self.name, instance, timeout_s=0.5)
            if info is None:
                return {"planner": self.name, "instance": instance, "transport": "zenoh"}
            self._infos[instance] = {**info, "transport": "zenoh"}
        return self._infos[instance]

    def info(self) -> dict[str, Any]:
        """The serving instance's info (episode.json "planner"), picking it if needed."""
        try:
            instance = self._pick()
        except PlannerUnavailable:
            return {"planner": self.name, "transport": "zenoh", "instance": None}
        return self._info_of(instance)

    def final_info(self) -> dict[str, Any]:
        """The info of the instance that sent the last target (after a failover: the one that
        finished the episode), with the instances used in order."""
        answered = [i for i in self._used if i in self._answered]
        if not answered:
            return {"planner": self.name, "transport": "zenoh", "instance": None, "instances_used": list(self._used)}
        return {**self._info_of(answered[-1]), "instances_used": list(dict.fromkeys(self._used))}

    def stats(self) -> dict[str, Any]:
        rtt = np.asarray(self._rtts_ms) if self._rtts_ms else np.zeros(1)
        return {
            "transport": "zenoh", "planner_name": self.name, "namespace": self.namespace,
            "mode": "realtime" if self.realtime else "lockstep",
            "deadline_ms": round(self.deadline_s * 1e3, 3) if self.realtime else None,
            "timeout_s": self.timeout_s, "first_timeout_s": self.first_timeout_s,
            "instances_used": list(dict.fromkeys(self._used)),
            "spawned_planner": bool(self.spawned), **self._counts,
            "rtt_ms_p50": round(float(np.percentile(rtt, 50)), 3),
            "rtt_ms_p99": round(float(np.percentile(rtt, 99)), 3),
            "rtt_ms_max": round(float(rtt.max()), 3),
            "request_ms_max": round(self._request_ms_max, 3),
        }

    def close(self) -> None:
        if self._pool is not None:  # a pending get ends when the session closes: do not wait for it
            self._pool.shutdown(wait=False, cancel_futures=True)
        mine = {self._user.id} if self._user is not None else set()
        if self._user is not None:
            self._user.close()
        for child in self.spawned:
            child.stop(ignore=mine)
        self.spawned = []


class SpawnedPlanner:
    """A `p2dbm serve` subprocess started by the bridge, shared with every run that finds it.

    It joins the topology on its own (`child_topology`), in a session and process group of its
    own (a Ctrl-C or the end of its spawner does not reach it), under an instance id chosen
    here, with `--exit-when-unused`. The spawner holds a UserToken on the name until `stop`."""

    def __init__(self, planner: str, namespace: str, connect: str | list[str], extra: list[str] | tuple[str, ...] = (),
                 session: Any = None):
        root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])))
        self.planner, self.namespace, self.instance = planner, namespace, uuid.uuid4().hex[:8]
        self.session = session
        self.hold = UserToken(session, namespace, planner) if session is not None else None
        self.log = tempfile.NamedTemporaryFile("w+", prefix=f"p2dbm-serve-{planner}-", suffix=".log", delete=False)
        topology = ["--connect", connect] if isinstance(connect, str) else list(connect)
        cmd = [sys.executable, "-m", "p2dbm_cli", "serve", "--planner", planner, "--namespace", namespace,
               "--instance", self.instance, "--exit-when-unused", f"{SPAWNED_UNUSED_S:g}", *topology, *extra]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=True)

    def failure(self) -> str | None:
        """None while running; else a one-line reason from its log."""
        code = self.proc.poll()
        if code is None:
            return None
        self.log.flush()
        lines = [ln.strip() for ln in Path(self.log.name).read_text(errors="replace").splitlines() if ln.strip()]
        return f"exited with code {code}: {lines[-1] if lines else 'no output'} (log: {self.log.name})"

    def stop(self, grace_s: float = 2.0, ignore: set[str] = frozenset()) -> None:  # type: ignore[assignment]
        """Let go: stop the planner (SIGTERM, then SIGKILL) unless a client other than this
        process (`ignore`: its own run's token) still holds its name; then leave it running:
        it stops by itself once they are done."""
        mine = set(ignore) | ({self.hold.id} if self.hold is not None else set())
        if self.hold is not None:
            self.hold.close()
            self.hold = None
        if self.proc.poll() is None and self.session is not None:
            try:
                others = users(self.session, self.namespace, self.planner) - mine
            except Exception:  # noqa: BLE001 (the session is gone: nobody can be asked, so stop it)
                others = set()
            if others:
                if not self.log.closed:  # its output goes on to a file nobody reads: unlink it now
                    self.log.close()
                    os.unlink(self.log.name)
                return
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(grace_s)
        if not self.log.closed:
            self.log.close()
            if self.proc.returncode in (0, -15):
                os.unlink(self.log.name)


def registered(name: str) -> bool:
    """`name` is a planner this installation can start with `p2dbm serve --planner NAME`."""
    return name in planners.names()


def child_topology(endpoints: "transport.Endpoints | str") -> list[str]:
    """The `p2dbm serve` flags that make a spawned planner a process of the spawner's topology
    in its own right, reachable by the others when the spawner is gone: the local topology for a
    local spawner, the same routers for a client, a loopback listener linked to the spawner's
    endpoints for a peer. A bare endpoint (an older caller): local if it is a local slot."""
    if isinstance(endpoints, str):
        return [] if endpoints in transport.local_slots() else ["--connect", endpoints]
    if endpoints.local:
        return []
    if endpoints.mode == "client":
        return [a for e in endpoints.connect for a in ("--connect", e)]
    linked = [e.replace("0.0.0.0", "127.0.0.1") for e in endpoints.listen + endpoints.connect]
    return ["--listen", f"tcp/127.0.0.1:{transport.free_port()}", *(a for e in linked for a in ("--connect", e))]


def spawn_planner(session: Any, discovery: Discovery, name: str, namespace: str,
                  endpoints: "transport.Endpoints | str", serve_args: list[str] | tuple[str, ...] = (),
                  spawn_timeout_s: float = 60.0) -> SpawnedPlanner:
    """Start `p2dbm serve --planner name` and wait until that instance is alive; PlannerUnavailable
    (one line) if it exits or does not come up within spawn_timeout_s."""
    child = SpawnedPlanner(name, namespace, child_topology(endpoints), serve_args, session=session)
    deadline = time.monotonic() + spawn_timeout_s
    while time.monotonic() < deadline:
        discovery.wait_for(name, 0.1)
        if child.instance in discovery.instances(name):
            return child
        reason = child.failure()
        if reason:
            child.stop()
            raise PlannerUnavailable(f"spawned planner {name!r} {reason}")
        time.sleep(0.05)
    child.stop()
    raise PlannerUnavailable(f"spawned planner {name!r} did not come up within {spawn_timeout_s:g} s")


def find_or_spawn(session: Any, discovery: Discovery, name: str, namespace: str, connect: "str | transport.Endpoints",
                  spawn: bool = True, discover_s: float | None = None, spawn_timeout_s: float = 60.0,
                  serve_args: list[str] | tuple[str, ...] = ()) -> SpawnedPlanner | None:
    """Wait for an alive `name`; if none and `spawn` and `name` is a registered planner, start
    one (returned, for the caller to `stop`). Call discovery.settle first. connect: the
    spawner's Endpoints (or one endpoint of it), see child_topology.

    discover_s: how long to look before spawning (default 0.5 s) or refusing (default 5 s with
    `--no-spawn`, 2 s for a name that is not a registered planner). Raises PlannerUnavailable
    with a one-line reason."""
    can_spawn = spawn and registered(name)
    wait = discover_s if discover_s is not None else (0.5 if can_spawn else 2.0 if spawn else 5.0)
    if discovery.wait_for(name, wait):
        return None
    seen = ", ".join(f"{n}/{i}" for n, i in discovery.alive()) or "none"
    if not spawn:
        raise PlannerUnavailable(f"no planner {name!r} alive in namespace {namespace!r} after {wait:g} s "
                                 f"(alive: {seen}); start one with `p2dbm serve --planner {name}` or drop --no-spawn")
    if not can_spawn:
        raise PlannerUnavailable(f"no planner {name!r} alive in namespace {namespace!r} after {wait:g} s "
                                 f"(alive: {seen}), and {name!r} is not a planner this installation can start "
                                 f"({', '.join(planners.names())}); start it with "
                                 f"`p2dbm serve --planner PLANNER --name {name}`")
    return spawn_planner(session, discovery, name, namespace, connect, serve_args, spawn_timeout_s)


# ---- `p2dbm run` without --inproc (called by bridge/commands/run.py) ----------------------------
@dataclass(frozen=True)
class ClientConfig:
    """What `p2dbm run` needs to reach its planner over Zenoh (validated; built from the CLI)."""

    planner: str
    namespace: str = wire.DEFAULT_NAMESPACE
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    realtime: bool = False
    deadline_s: float = 0.1           # --realtime: the wait for a target each tick
    timeout_s: float = 10.0           # a planner silent this long is hung
    first_timeout_s: float = 120.0    # the wait for an instance's first target (model warm-up)
    spawn: bool = True                # start `p2dbm serve` if none is alive
    discover_s: float | None = None   # None: 0.5 s before spawning, 5 s before refusing
    checkpoint: str | None = None     # forwarded to a spawned planner; checked against a running one
    planner_kw: tuple[tuple[str, Any], ...] = ()   # the same
    monitor: bool = True              # publish scene/target/outcome for `p2dbm watch`

    def __post_init__(self) -> None:
        wire.check_chunk(self.planner, "planner name")
        wire.check_namespace(self.namespace)
        for what, v in (("--deadline-ms", self.deadline_s), ("--timeout-s", self.timeout_s),
                        ("--first-timeout-s", self.first_timeout_s)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{what} must be > 0")
        if self.discover_s is not None and not (math.isfinite(self.discover_s) and self.discover_s >= 0):
            raise ValueError("--discover-s must be >= 0")

    @classmethod
    def from_args(cls, args: Any) -> "ClientConfig":
        return cls(planner=args.planner, namespace=args.namespace, listen=tuple(args.listen),
                   connect=tuple(args.connect), realtime=args.realtime, deadline_s=args.deadline_ms / 1e3,
                   timeout_s=args.timeout_s, first_timeout_s=args.first_timeout_s, spawn=not args.no_spawn,
                   discover_s=args.discover_s, checkpoint=str(args.checkpoint) if args.checkpoint else None,
                   planner_kw=tuple(sorted(planners.parse_options(args.planner, args.planner_kw).items())),
                   monitor=not args.no_monitor)

    def serve_args(self) -> list[str]:
        """The `p2dbm serve` options that give a spawned planner this configuration."""
        out = ["--checkpoint", self.checkpoint] if self.checkpoint else []
        for k, v in self.planner_kw:
            out += ["--planner-kw", f"{k}={str(v).lower() if isinstance(v, bool) else v}"]
        return out


def add_run_arguments(p: Any) -> None:
    g = p.add_argument_group("planner over Zenoh (without --inproc)")
    g.add_argument("--realtime", action="store_true",
                   help="do not wait for a late planner: reuse the last target and count the miss")
    g.add_argument("--deadline-ms", type=float_in(0, 60_000), default=100.0, metavar="MS",
                   help="--realtime: how long a tick waits for its target (default 100 = one tick)")
    g.add_argument("--timeout-s", type=float_in(0, 3600), default=10.0, metavar="S",
                   help="a planner that does not answer within this is hung: fail over or end the episode (default 10)")
    g.add_argument("--first-timeout-s", type=float_in(0, 3600), default=120.0, metavar="S",
                   help="the wait for an instance's first answer of a run, while it builds and warms up its "
                        "planner (default 120; a dead or stopped planner is still noticed within 2 s)")
    g.add_argument("--no-spawn", action="store_true",
                   help="refuse to start a planner service when none of that name is alive")
    g.add_argument("--discover-s", type=float_in(0, 600, lo_open=False), default=None, metavar="S",
                   help="how long to look for an alive planner before spawning (0.5) or refusing (5)")
    g.add_argument("--record", type=Path, default=None, metavar="FILE.mcap", help="record every scene and target to MCAP")
    g.add_argument("--no-monitor", action="store_true", help="do not publish scene/target/outcome for `p2dbm watch`")
    transport.add_arguments(p)


class Link:
    """One Zenoh session per `p2dbm run`, shared by the planner client and the monitor hook;
    `close` is bounded (transport.close_session)."""

    def __init__(self, cfg: ClientConfig):
        try:
            self.session, self.endpoints = transport.open_session(cfg.listen, cfg.connect)
        except (ValueError, ConnectionError) as e:
            raise PlannerUnavailable(str(e)) from None
        self.namespace = cfg.namespace
        self.discovery = Discovery(self.session, self.namespace)

    def close(self) -> None:
        self.discovery.close()
        transport.close_session(self.session)


def _check_running(planner: RemotePlanner, cfg: ClientConfig) -> None:
    """Refuse --planner-kw / --checkpoint that the already-running instances were not started with."""
    if not cfg.planner_kw and not cfg.checkpoint:
        return
    want = dict(cfg.planner_kw)
    sha = file_sha256(cfg.checkpoint) if cfg.checkpoint else None
    for instance in planner.discovery.instances(cfg.planner):
        info = planner._info_of(instance)
        have = info.get("planner_kw")
        wrong = sorted(k for k, v in want.items() if have is None or k not in have or have[k] != v)
        if wrong or (sha is not None and info.get("checkpoint_sha256") != sha):
            what = ", ".join(f"{k}={want[k]}" for k in wrong) or f"--checkpoint {cfg.checkpoint}"
            raise PlannerUnavailable(
                f"planner {cfg.planner!r} instance {instance} is already running without {what} "
                f"(its options: {have if have is not None else 'unknown'}); restart it with those options "
                f"or run without them")




@contextlib.contextmanager
def open_remote_planner(cfg: ClientConfig, link: Link) -> Iterator[RemotePlanner]:
    """A RemotePlanner for `p2dbm run` (spawning `p2dbm serve` if none is alive); lets go of a
    spawned planner after (SpawnedPlanner.stop). PlannerUnavailable (one line) if there is none to use."""
    user = UserToken(link.session, link.namespace, cfg.planner)  # before looking: what we find stays
    try:
        link.discovery.settle(link.session, link.endpoints)
        spawned = find_or_spawn(link.session, link.discovery, cfg.planner, link.namespace,
                                link.endpoints, spawn=cfg.spawn, discover_s=cfg.discover_s,
                                serve_args=cfg.serve_args())
    except BaseException:
        user.close()
        raise
    respawn = None
    if cfg.spawn and registered(cfg.planner):
        respawn = functools.partial(spawn_planner, link.session, link.discovery, cfg.planner, link.namespace,
                                    link.endpoints, cfg.serve_args())
    planner = RemotePlanner(link.session, link.discovery, cfg.planner, link.namespace,
                            timeout_s=cfg.timeout_s, realtime=cfg.realtime, deadline_s=cfg.deadline_s,
                            spawned=spawned, first_timeout_s=cfg.first_timeout_s, respawn=respawn, user=user)
    try:
        if spawned is None:
            _check_running(planner, cfg)
        yield planner
    finally:
        planner.close()
