"""`p2dbm serve --planner NAME`: host a registered planner over Zenoh until SIGTERM or Ctrl-C."""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from planner_service import transport
from planner_service.arguments import int_at_least
from planner_service.errors import UserError
from planner_service.planners import parse_kwargs
from planner_service.service import PlannerService


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner", required=True, help="registered planner to host (see `p2dbm planners --local`)")
    parser.add_argument("--name", default=None, help="name to serve it under (default: the planner's name)")
    parser.add_argument("--instance", default=None, help="instance id (default: random)")
    parser.add_argument("--checkpoint", default=None, metavar="PATH", help="model checkpoint, for learned planners")
    parser.add_argument("--planner-kw", action="append", default=[], metavar="KEY=VALUE",
                        help="planner option, repeatable (e.g. replan_every=5 samples=4)")
    parser.add_argument("--workers", type=int_at_least(1), default=2, help="worker threads (default 2)")
    transport.add_arguments(parser)


def _raise_interrupt(*_: object) -> None:
    raise KeyboardInterrupt


def main(args: argparse.Namespace) -> int:
    if args.checkpoint and not os.path.isfile(args.checkpoint):
        raise UserError(f"checkpoint {args.checkpoint!r} not found")

    transport.check_args(args)
    try:
        service = PlannerService(args.planner, name=args.name, namespace=args.namespace,
                                 checkpoint=args.checkpoint, workers=args.workers, instance=args.instance,
                                 planner_kw=parse_kwargs(args.planner_kw))
    except ValueError as e:
        raise UserError(str(e)) from None
    signal.signal(signal.SIGTERM, _raise_interrupt)
    session, ep = transport.session_from_args(args)
    try:
        service.start(session)
        print(f"p2dbm serve: {args.planner} as {service.name}/{service.instance} on {args.namespace} "
              f"({ep.mode}, listen={list(ep.listen)}, connect={list(ep.connect)})", file=sys.stderr, flush=True)
        stop = threading.Event()
        while not stop.wait(1.0):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        service.stop()
        transport.close_session(session)
    print(f"p2dbm serve: stopped after {service.counts['requests']} requests "
          f"({service.counts['errors']} errors)", file=sys.stderr)
    return 0
