"""Zenoh sessions for both sides: safe defaults, one place that sets every transport number.

Topologies (see README "Topology"):
- **local** (no --listen, no --connect): loopback only, multicast scouting off, no process is
  a hub. There are `LOCAL_SLOTS` well-known loopback ports (7447-7454, or from
  `$P2DBM_LOCAL_PORT`); a process listens on the first free one (a random port when all are
  taken) and connects to all the others, retrying every <= 0.5 s in the background. So every
  process is linked to every other directly: killing or stopping any one of them leaves the
  others linked, and a process started later finds the survivors through any slot still held.
- **--listen ENDPOINT** (and optionally --connect): a peer listening there.
- **--connect ENDPOINT** alone (repeatable, e.g. `tcp/router-host:7447`): client mode behind a
  Zenoh router (`zenohd`, the eclipse/zenoh image): many machines, no peer mesh.

Security (README "Topology"): `--zenoh-config FILE`, a Zenoh configuration as `zenohd` takes
it (JSON5), is the base of every session the process opens, and of the sessions of the
processes it starts (a spawned planner, an eval worker: `ZENOH_CONFIG_ENV` carries it): TLS
and mutual TLS (`transport/link/tls/...` with `tls/HOST:PORT` endpoints), user/password
authentication (`transport/auth/usrpwd/...`), access control. Mode and endpoints always come
from the flags; any other key the file sets wins over ours (`make_config`).

A hung peer (SIGSTOP) is dropped after the link lease (`LEASE_MS`): its liveliness tokens
disappear and queries waiting on it end with no reply. `close_session` never blocks for more
than `CLOSE_TIMEOUT_S` (zenoh's own close waits up to ~10 s on a hung peer).

Never fork after a session was opened in this process (the child inherits zenoh's runtime
threads in an unusable state and hangs): child processes
are started with subprocess only. Key expressions live in `planner_service.wire`.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import re
import socket
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import zenoh

from planner_service.errors import UserError
from planner_service.wire import DEFAULT_NAMESPACE, check_namespace

LOCAL_BASE_PORT = 7447
LOCAL_PORT_ENV = "P2DBM_LOCAL_PORT"
"""Environment variable: first port of the local slots (e.g. for tests or a second setup)."""
LOCAL_SLOTS = 8
LEASE_MS = 1000
"""Link lease: a hung peer is dropped after this (zenoh default 10 s): well inside the 2 s
a run may take to notice a dead or hung planner."""
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
"""Background reconnect to unreachable connect endpoints (a slot taken over later is joined within 0.5 s)."""
CLIENT_CONNECT_TIMEOUT_MS = 5000
"""A client retries its router this long before failing (routers may start after clients)."""
CLOSE_TIMEOUT_S = 0.5
ZENOH_CONFIG_ENV = "P2DBM_ZENOH_CONFIG"
"""Environment variable: the Zenoh configuration file every session is built on (--zenoh-config
sets it for the process and its children)."""
FLAG_KEYS = ("mode", "listen/endpoints", "connect/endpoints")
"""Config keys that only --listen/--connect set: a configuration file's values for them are replaced."""
SETTLE_S = 1.5
"""How long `wait_connected` waits for the links to the processes already listening."""
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
_UNCLOSED: list[Any] = []
_THREAD = threading.local()  # kept in the thread's Python thread state: a new state starts without `kept`


@dataclass(frozen=True)
class Endpoints:
    """Where a session listens and what it connects to. mode: "peer" or "client"."""

    mode: str
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    local: bool = False  # the local topology (no --listen, no --connect)

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"mode {self.mode!r} must be peer, client or router")
        for e in self.listen + self.connect:
            check_endpoint(e)

    @property
    def reachable(self) -> str:
        """An endpoint another local process can connect to in order to join this session."""
        return (self.listen or self.connect)[0]


def check_endpoint(endpoint: str) -> str:
    if not _ENDPOINT.match(endpoint):
        raise ValueError(f"endpoint {endpoint!r} must look like tcp/HOST:PORT")
    return endpoint


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def local_slots() -> list[str]:
    """The well-known loopback endpoints of the local topology."""
    raw = os.environ.get(LOCAL_PORT_ENV, "")
    base = LOCAL_BASE_PORT
    if raw:
        if not raw.isdigit() or not 1024 <= int(raw) <= 65535 - LOCAL_SLOTS:
            raise ValueError(f"{LOCAL_PORT_ENV}={raw!r} must be a port in [1024, {65535 - LOCAL_SLOTS}]")
        base = int(raw)
    return [f"tcp/127.0.0.1:{base + i}" for i in range(LOCAL_SLOTS)]


def _port(endpoint: str) -> tuple[str, int] | None:
    m = re.match(r"^tcp/([^:/]+|\[[^\]]+\]):(\d+)$", endpoint)
    return (m.group(1).strip("[]"), int(m.group(2))) if m else None


def _listening(endpoint: str) -> bool:
    """Something accepts TCP connections there (a process holds that port)."""
    hp = _port(endpoint)
    if hp is None:
        return False
    try:
        with socket.create_connection(hp, timeout=0.2):
            return True
    except OSError:
        return False


def _zerror(e: Exception) -> str:
    """zenoh's message without its source location and on one line."""
    return " ".join(str(e).split(" at /")[0].split())


def base_config() -> Any:
    """The configuration file of $P2DBM_ZENOH_CONFIG, or zenoh's defaults; ValueError (one line)
    if it cannot be read."""
    path = os.environ.get(ZENOH_CONFIG_ENV, "")
    if not path:
        return zenoh.Config()
    try:
        return zenoh.Config.from_file(path)
    except zenoh.ZError as e:
        raise ValueError(f"--zenoh-config {path}: {_zerror(e)}") from None


def make_config(ep: Endpoints, lease_ms: int = LEASE_MS) -> Any:
    """Our settings for `ep` over the configuration file's (base_config): the file keeps every
    key it sets but mode and endpoints (FLAG_KEYS)."""
    conf, default = base_config(), zenoh.Config()
    values: dict[str, Any] = {
        "mode": ep.mode,
        "listen/endpoints": list(ep.listen),
        "connect/endpoints": list(ep.connect),
        "scouting/multicast/enabled": False,
        "transport/link/tx/lease": lease_ms,
        # implicit SHM silently drops queries under CPU load (zenoh#2628): off
        "transport/shared_memory/enabled": False,
    }
    if ep.mode == "client":
        values["connect/timeout_ms"] = CLIENT_CONNECT_TIMEOUT_MS
    else:  # open at once; wait_connected waits for the links where it matters
        values["scouting/delay"] = 0
        values["connect/retry"] = CONNECT_RETRY
    for key, value in values.items():
        if key in FLAG_KEYS or conf.get_json(key) == default.get_json(key):
            conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(listen: list[str] | tuple[str, ...] = (), connect: list[str] | tuple[str, ...] = ()) -> tuple[Any, Endpoints]:
    """Open a session for --listen/--connect (see the module docstring); returns it and its endpoints.

    Raises ConnectionError with a one-line reason if zenoh refuses (bad endpoint, port taken,
    router unreachable)."""
    listen, connect = tuple(listen), tuple(connect)
    if connect and not listen:
        candidates = [Endpoints("client", (), connect)]
    elif listen or connect:
        candidates = [Endpoints("peer", listen, connect)]
    else:  # local: the first free slot, connected to every other slot
        slots = local_slots()
        candidates = [Endpoints("peer", (s,), tuple(x for x in slots if x != s), local=True) for s in slots]
        candidates.append(Endpoints("peer", (f"tcp/127.0.0.1:{free_port()}",), tuple(slots), local=True))
    error = ""
    for ep in candidates:
        try:
            return zenoh.open(make_config(ep)), ep
        except zenoh.ZError as e:
            error = _zerror(e)
    hint = ""
    if "Unable to connect" in error:
        hint = ("; nothing answered there, or it refused this process: a planner or router that asks for TLS "
                "or a user/password needs --zenoh-config with them")
    raise ConnectionError(f"cannot open a Zenoh session ({error}){hint}")


def wait_connected(session: Any, ep: Endpoints, timeout_s: float = SETTLE_S) -> int:
    """Wait until this session is linked to every process listening on its connect endpoints
    (or timeout_s: a hung process accepts TCP but never completes the handshake). Returns the
    number of linked peers or routers. Call before concluding that nobody is there."""
    expected = sum(_listening(e) for e in ep.connect) if ep.mode == "peer" else min(1, len(ep.connect))
    deadline = time.monotonic() + timeout_s
    while True:
        info = session.info
        n = len(list(info.peers_zid() if ep.mode == "peer" else info.routers_zid()))
        if n >= expected or time.monotonic() >= deadline:
            return n
        time.sleep(0.01)


def close_session(session: Any, timeout_s: float = CLOSE_TIMEOUT_S) -> bool:
    """Close, but never block for more than timeout_s (a hung peer can make zenoh's close wait
    ~10 s and then raise). False if it did not finish: `p2dbm_cli.main` then ends
    the process with os._exit once its result is written."""
    done = threading.Event()

    def close() -> None:
        try:
            session.close()
        except Exception:  # noqa: BLE001 (close timed out or already closed: nothing to keep)
            pass
        finally:
            done.set()

    threading.Thread(target=close, name="zenoh-close", daemon=True).start()
    if done.wait(timeout_s):
        return True
    _UNCLOSED.append(session)
    return False


def keep_thread_state() -> None:
    """Keep the calling thread's Python thread state from now on; call it first in a callback
    declared with `zenoh.handlers.Callback(f, indirect=False)`, which runs on one of zenoh's own
    (Rust) threads.

    zenoh-python (pyo3) wraps every such call in PyGILState_Ensure/Release. On a thread with no
    thread state of its own, Ensure creates one and Release deletes it again, so each request
    built and tore down a thread state, and with it the 16 KB frame stack that CPython 3.11
    maps for it: an mmap, a page fault and a munmap per request (results/speed/2026-12-17_transport:
    about one minor fault per request before, ~0.1 after; a munmap may also make the kernel
    interrupt the other CPU to flush its TLB, not measured). One more Ensure, never released,
    keeps the count above zero: Release then only lets go of the GIL, and the next callback on
    this thread reuses the state. Cost: one thread state per zenoh thread that ever ran such a
    callback (a few per process), freed when the interpreter finalizes; as before, no callback
    may run by then (undeclare first, as PlannerService.stop does). On a thread that already
    has a permanent state (a Python thread), it only raises that count."""
    if getattr(_THREAD, "kept", False):
        return
    if sys.implementation.name == "cpython":
        ctypes.pythonapi.PyGILState_Ensure()  # the GIL is held here, so this returns at once
    _THREAD.kept = True


def unclosed_sessions() -> int:
    """Sessions whose close_session timed out in this process."""
    return len(_UNCLOSED)


def _endpoint_arg(raw: str) -> str:
    try:
        return check_endpoint(raw)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _namespace_arg(raw: str) -> str:
    try:
        return check_namespace(raw)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """--listen, --connect, --namespace: the same three flags on every networked command
    (checked by argparse, before any session opens)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", type=_endpoint_arg,
                   help="listen here as a peer, e.g. tcp/127.0.0.1:7460 (default: a free local slot, "
                        f"{LOCAL_BASE_PORT}-{LOCAL_BASE_PORT + LOCAL_SLOTS - 1} or ${LOCAL_PORT_ENV})")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", type=_endpoint_arg,
                   help="alone: join a Zenoh router in client mode, e.g. tcp/HOST:7447 (repeatable); "
                        "with --listen: a peer to link to")
    g.add_argument("--namespace", default=DEFAULT_NAMESPACE, metavar="NS", type=_namespace_arg,
                   help=f"key prefix, so parallel setups never cross (default {DEFAULT_NAMESPACE})")
    g.add_argument("--zenoh-config", default=os.environ.get(ZENOH_CONFIG_ENV) or None, metavar="FILE.json5",
                   help="a Zenoh configuration (JSON5, as zenohd takes) for TLS, mutual TLS, user/password "
                        f"authentication or access control; also for the processes this one starts (default ${ZENOH_CONFIG_ENV})")


def check_args(args: argparse.Namespace) -> None:
    """What argparse cannot check: the environment and --zenoh-config. UserError, before any
    session opens. Exports the configuration file (absolute) to this process's sessions and children."""
    path = getattr(args, "zenoh_config", None)
    if path:
        if not os.path.isfile(path):
            raise UserError(f"--zenoh-config {path}: no such file")
        os.environ[ZENOH_CONFIG_ENV] = os.path.abspath(path)
        try:
            base_config()
        except ValueError as e:
            raise UserError(str(e)) from None
    if not (args.listen or args.connect):
        try:
            local_slots()
        except ValueError as e:
            raise UserError(str(e)) from None


def session_from_args(args: argparse.Namespace) -> tuple[Any, Endpoints]:
    """open_session for parsed --listen/--connect/--namespace; UserError on bad values."""
    check_args(args)
    try:
        return open_session(args.listen, args.connect)
    except (ValueError, ConnectionError) as e:
        raise UserError(str(e)) from None
