"""`p2dbm serve --planner NAME`: host a registered planner over Zenoh until SIGTERM or Ctrl-C."""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from planner_service import transport
from planner_service.arguments import float_in, int_at_least
from planner_service.errors import UserError
from planner_service.planners import parse_options
from planner_service.service import PlannerService


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner", required=True, help="registered planner to host (see `p2dbm planners --local`)")
    parser.add_argument("--name", default=None, help="name to serve it under (default: the planner's name)")
    parser.add_argument("--instance", default=None, help="instance id (default: random)")
    parser.add_argument("--checkpoint", default=None, metavar="PATH", help="model checkpoint, for learned planners")
    parser.add_argument("--planner-kw", action="append", default=[], metavar="KEY=VALUE",
                        help="planner option, repeatable (e.g. replan_every=5 samples=4)")
    parser.add_argument("--workers", type=int_at_least(1), default=2, help="worker threads (default 2)")
    parser.add_argument("--exit-when-unused", type=float_in(0, 3600), default=None, metavar="S",
                        help="stop once no client of this name has been alive for S seconds (set for the "
                             "planners that `p2dbm run` and `p2dbm eval` spawn; default: serve until stopped)")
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
                                 planner_kw=parse_options(args.planner, args.planner_kw),
                                 exit_when_unused_s=args.exit_when_unused)
    except ValueError as e:
        raise UserError(str(e)) from None
    signal.signal(signal.SIGTERM, _raise_interrupt)
    session, ep = transport.session_from_args(args)
    try:
        service.start(session)
        print(f"p2dbm serve: {args.planner} as {service.name}/{service.instance} on {args.namespace} "
              f"({ep.mode}, listen={list(ep.listen)}, connect={list(ep.connect)})", file=sys.stderr, flush=True)
        stop = threading.Event()
        while not stop.wait(0.2):
            if service.unused():
                print(f"p2dbm serve: no client of {service.name!r} for {args.exit_when_unused:g} s: stopping",
                      file=sys.stderr, flush=True)
                break
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        service.stop()
        transport.close_session(session)
    print(f"p2dbm serve: stopped after {service.counts['requests']} requests "
          f"({service.counts['errors']} errors)", file=sys.stderr)
    return 0
