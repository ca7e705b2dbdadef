"""Zenoh sessions for both sides: safe defaults, one place that sets every transport number.

Topologies (see README "Swapping planners over the network"):
- **local** (no --listen, no --connect): loopback only, multicast scouting off. The first
  process binds the local hub `tcp/127.0.0.1:7447`; later ones listen on a free loopback port
  and connect to the hub, and gossip completes the peer mesh. This is what lets
  `p2dbm serve &` and `p2dbm planners` find each other on one machine with no router.
- **--listen ENDPOINT**: a peer listening there (others --connect to it).
- **--connect ENDPOINT** (repeatable, e.g. `tcp/router-host:7447`): client mode behind a Zenoh
  router (`zenohd`, the eclipse/zenoh image): many machines, no peer mesh.

Never fork after a session was opened in this process (zenoh_notes.md 6.1): child processes
are started with subprocess only. Key expressions live in `planner_service.wire`.
"""
from __future__ import annotations

import argparse
import json
import re
import socket
from dataclasses import dataclass
from typing import Any

LOCAL_HUB = "tcp/127.0.0.1:7447"
LEASE_MS = 2000
"""Link lease: a hung peer's liveliness token disappears after this (zenoh default 10 s)."""
CLIENT_CONNECT_TIMEOUT_MS = 5000
"""A client retries its router this long before failing (routers may start after clients)."""
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


@dataclass(frozen=True)
class Endpoints:
    """Where a session listens and what it connects to. mode: "peer" or "client"."""

    mode: str
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()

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


def make_config(ep: Endpoints, lease_ms: int = LEASE_MS) -> Any:
    import zenoh

    conf = zenoh.Config()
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
    for key, value in values.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(listen: list[str] | tuple[str, ...] = (), connect: list[str] | tuple[str, ...] = (),
                 hub: str = LOCAL_HUB) -> tuple[Any, Endpoints]:
    """Open a session for --listen/--connect (see the module docstring); returns it and its endpoints.

    Raises ConnectionError with a one-line reason if zenoh refuses (bad endpoint, port taken,
    router unreachable)."""
    import zenoh

    listen, connect = tuple(listen), tuple(connect)
    if connect and not listen:
        candidates = [Endpoints("client", (), connect)]
    elif listen or connect:
        candidates = [Endpoints("peer", listen, connect)]
    else:  # local: be the hub, or join it
        candidates = [Endpoints("peer", (hub,)),
                      Endpoints("peer", (f"tcp/127.0.0.1:{free_port()}",), (hub,))]
    error = ""
    for ep in candidates:
        try:
            return zenoh.open(make_config(ep)), ep
        except zenoh.ZError as e:
            error = str(e).split(" at /")[0]
    raise ConnectionError(f"cannot open a Zenoh session ({error})")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """--listen, --connect, --namespace: the same three flags on every networked command."""
    from planner_service.wire import DEFAULT_NAMESPACE

    g = parser.add_argument_group("zenoh")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="listen here as a peer, e.g. tcp/127.0.0.1:7450 (default: the local loopback hub)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="join a Zenoh router in client mode, e.g. tcp/HOST:7447 (repeatable)")
    g.add_argument("--namespace", default=DEFAULT_NAMESPACE, metavar="NS",
                   help=f"key prefix, so parallel setups never cross (default {DEFAULT_NAMESPACE})")


def session_from_args(args: argparse.Namespace) -> tuple[Any, Endpoints]:
    """open_session for parsed --listen/--connect/--namespace; UserError on bad values."""
    from bridge.cli import UserError
    from planner_service.wire import check_namespace

    try:
        check_namespace(args.namespace)
        for e in args.listen + args.connect:
            check_endpoint(e)
        return open_session(args.listen, args.connect)
    except (ValueError, ConnectionError) as e:
        raise UserError(str(e)) from None
