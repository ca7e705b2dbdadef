"""`p2dbm planners`: the planner instances alive on the Zenoh network, with their info."""
from __future__ import annotations

import argparse
import json

from bridge.client import Discovery, query_info
from planner_service import planners, transport
from planner_service.arguments import float_in


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--wait-s", type=float_in(0, 600, lo_open=False), default=1.0,
                        help="at most this long for the links to the running processes to come up and, while none is found, to keep asking (default 1)")
    parser.add_argument("--json", action="store_true", help="print one JSON object per instance")
    parser.add_argument("--local", action="store_true", help="list the planners this installation can host, and exit")
    transport.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    if args.local:
        print("\n".join(planners.names()))
        return 0
    session, ep = transport.session_from_args(args)
    try:
        discovery = Discovery(session, args.namespace)
        discovery.settle(session, ep, timeout_s=args.wait_s, until_found=True)  # every linked process has answered
        alive = discovery.alive()
        rows = [(name, inst, query_info(session, args.namespace, name, inst, timeout_s=0.5)) for name, inst in alive]
        discovery.close()
    finally:
        transport.close_session(session)
    if args.json:
        for name, inst, info in rows:
            print(json.dumps({"name": name, "instance": inst, "info": info}))
        return 0
    if not rows:
        print(f"no planners alive in namespace {args.namespace!r}")
        return 0
    print(f"{'NAME':<16} {'INSTANCE':<10} {'PLANNER':<14} {'MODEL':<14} {'CHECKPOINT':<14} HOST/PID")
    for name, inst, info in rows:
        info = info or {}
        sha = (info.get("checkpoint_sha256") or "-")[:12]
        print(f"{name:<16} {inst:<10} {str(info.get('planner', '?')):<14} {str(info.get('model', '?')):<14} "
              f"{sha:<14} {info.get('host', '?')}/{info.get('pid', '?')}")
    return 0
