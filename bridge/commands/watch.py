"""`p2dbm watch`: a live one-line status per running episode, from any machine on the network.

Subscribes to `<ns>/sim/*/{scene,target,outcome}` (callbacks that only update a dict, so
nothing can back up into the session) and reprints every --every seconds: tick, sim time, ego speed, the planner's
compute time, and the outcome once the run ends."""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time

from planner_service import transport, wire
from planner_service.arguments import float_in


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", default="*", type=_run_arg, help="only this run id (default: every run)")
    parser.add_argument("--every", type=float_in(0, 3600), default=1.0, metavar="S", help="print interval (default 1 s)")
    parser.add_argument("--duration", type=float_in(0, 1e7, lo_open=False), default=0.0, metavar="S",
                        help="stop after S seconds (0: until Ctrl-C)")
    parser.add_argument("--exit-on-outcome", action="store_true", help="stop once every run seen has ended")
    transport.add_arguments(parser)


def _run_arg(raw: str) -> str:
    if not raw:
        raise argparse.ArgumentTypeError("expected a run id or *")
    return raw if raw == "*" else wire.key_chunk(raw)  # the key chunk the bridge publishes that run under


class Board:
    """Latest status per run, fed by Zenoh callbacks (Python state only, no Zenoh calls)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.runs: dict[str, dict] = {}

    def on_sample(self, sample) -> None:
        parts = str(sample.key_expr).split("/")
        run, kind = parts[-2], parts[-1]
        try:
            data = sample.payload.to_bytes()
            with self.lock:
                row = self.runs.setdefault(run, {"tick": None, "t_s": None, "speed_mps": None,
                                                 "compute_ms": None, "outcome": None})
                if kind == "scene":
                    s = wire.decode_scene(data)
                    row.update(tick=s.seq, t_s=s.t_s, speed_mps=s.ego_speed_mps, scenario=s.scenario)
                elif kind == "target":
                    row["compute_ms"] = wire.decode_target(data).compute_ms
                elif kind == "outcome":
                    o = json.loads(data)
                    row["outcome"] = f"{o.get('outcome')} ({o.get('detail')})"
                row["seen"] = time.monotonic()
        except (wire.WireError, ValueError):
            pass

    def lines(self) -> list[str]:
        def fmt(v, spec):
            return format(v, spec) if v is not None else "-"

        with self.lock:
            return [f"{run}: tick {fmt(r['tick'], 'd')} t {fmt(r['t_s'], '.1f')} s "
                    f"speed {fmt(r['speed_mps'] and r['speed_mps'] * 3.6, '.0f')} km/h "
                    f"planner {fmt(r['compute_ms'], '.2f')} ms "
                    f"{'-> ' + r['outcome'] if r['outcome'] else 'running'}" for run, r in sorted(self.runs.items())]


def main(args: argparse.Namespace) -> int:
    session, _ = transport.session_from_args(args)
    board = Board()
    subs = [session.declare_subscriber(wire.sim_pattern(args.namespace, args.run, kind), board.on_sample)
            for kind in wire.SIM_KINDS]
    t_end = time.monotonic() + args.duration if args.duration > 0 else float("inf")
    try:
        while time.monotonic() < t_end:
            time.sleep(min(args.every, max(0.0, t_end - time.monotonic())))
            for line in board.lines():
                print(line, flush=True)
            if args.exit_on_outcome and board.runs and all(r["outcome"] for r in board.runs.values()):
                break
    except KeyboardInterrupt:
        pass
    finally:
        for s in subs:
            s.undeclare()
        transport.close_session(session)
    if not board.runs:
        print(f"no runs seen in namespace {args.namespace!r}", file=sys.stderr)
    return 0
