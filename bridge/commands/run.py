"""`p2dbm run`: one episode, headless, written to OUT/episode.json.

    p2dbm run --scenario onramp_short --seed 0 --planner autopilot --inproc --out runs/x [--render x.gif]
    p2dbm run --net my.net.xml --from E1 --to E9 --planner autopilot --inproc --out runs/byo
"""
from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="onramp_short", help="scenario name (see `p2dbm scenarios`)")
    p.add_argument("--seed", type=int, default=0, help="traffic initialisation (0-19 = benchmark)")
    p.add_argument("--planner", default="autopilot", help="planner name (autopilot, data_policy, sumo, ...)")
    p.add_argument("--inproc", action="store_true", help="run the planner in this process (no Zenoh)")
    p.add_argument("--out", type=Path, default=Path("runs/latest"), help="output folder for episode.json")
    p.add_argument("--render", type=Path, default=None, metavar="FILE.gif", help="draw a top-down animated GIF")
    p.add_argument("--time-limit", type=float, default=None, metavar="S", help="override the scenario's time limit (smoke tests)")
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint for a learned planner (--inproc)")
    p.add_argument("--planner-kw", action="append", default=[], metavar="KEY=VALUE",
                   help="planner option with --inproc, repeatable (e.g. replan_every=5)")
    byo = p.add_argument_group("bring your own network")
    byo.add_argument("--net", type=Path, default=None, metavar="FILE.net.xml", help="any SUMO network")
    byo.add_argument("--from", dest="from_edge", default=None, metavar="EDGE", help="ego start edge")
    byo.add_argument("--to", dest="to_edge", default=None, metavar="EDGE", help="ego goal edge")
    byo.add_argument("--flow-rate", type=float, default=0.3, metavar="VPS", help="vehicles/s per lane on the ego's route (BYO)")
    add = _client_fn("add_run_arguments")  # the Zenoh side adds its own flags
    if add is not None:
        add(p)


def _client_fn(name: str):
    """Optional hooks of the Zenoh client module (bridge/client.py):
    add_run_arguments(parser), run_hooks(args) -> list of episode hooks,
    open_remote_planner(args) -> context manager yielding a planner."""
    try:
        from bridge import client  # noqa: PLC0415
    except ImportError:
        return None
    return getattr(client, name, None)


def _scenario(args: argparse.Namespace):
    import sumo_scenarios  # noqa: PLC0415
    from bridge.cli import UserError  # noqa: PLC0415

    if args.net is None:
        try:
            return sumo_scenarios.load(args.scenario)
        except ValueError as e:
            raise UserError(str(e)) from None
    from bridge.byo import byo_scenario  # noqa: PLC0415

    try:
        return byo_scenario(args.net, args.from_edge, args.to_edge, args.flow_rate, args.time_limit or 60.0)
    except (ValueError, FileNotFoundError) as e:
        raise UserError(str(e)) from None


@contextlib.contextmanager
def open_planner(args: argparse.Namespace):
    """The planner for this run: None for the bridge-side `sumo` driver, an in-process planner
    with --inproc, else a Zenoh client (bridge.client)."""
    from bridge.cli import UserError  # noqa: PLC0415
    from bridge.episode import SUMO_PLANNER  # noqa: PLC0415

    if args.planner == SUMO_PLANNER:
        yield None
        return
    if args.inproc:
        from planner_service import planners  # noqa: PLC0415

        try:
            kw = dict(planners.parse_kwargs(args.planner_kw), **({"checkpoint": args.checkpoint} if args.checkpoint else {}))
            planner = planners.make(args.planner, **kw)
        except (ValueError, FileNotFoundError) as e:
            raise UserError(str(e)) from None
        yield planner
        return
    open_remote = _client_fn("open_remote_planner")
    if open_remote is None:
        raise UserError("the Zenoh planner client is not available in this build; pass --inproc")
    with open_remote(args) as planner:
        yield planner


def main(args: argparse.Namespace) -> int:
    from bridge.cli import UserError  # noqa: PLC0415
    from bridge.episode import EXIT_PLANNER_UNAVAILABLE, EpisodeConfig, SumoError, run_episode, write_episode  # noqa: PLC0415

    scen = _scenario(args)
    hooks = []
    if args.render is not None:
        from bridge.render import GifRecorder  # noqa: PLC0415
        from bridge.roadmap import RoadMap  # noqa: PLC0415

        hooks.append(GifRecorder(args.render, RoadMap.load(scen.net_file)))
    run_hooks = _client_fn("run_hooks")
    if run_hooks is not None:
        hooks += run_hooks(args)
    cfg = EpisodeConfig(scenario=scen.name, seed=args.seed, planner=args.planner, time_limit_s=args.time_limit)
    try:
        with open_planner(args) as planner:
            result = run_episode(cfg, planner, hooks, scenario=scen)
    except SumoError as e:
        raise UserError(str(e)) from None
    path = write_episode(result, args.out)
    r = result
    print(f"{r['scenario']} seed {r['seed']} planner {r['planner']}: {r['outcome'].upper()} ({r['detail']}) "
          f"after {r['sim_time_s']:.1f} s, {r['distance_m']:.0f} m, mean {r['mean_speed_mps'] * 3.6:.0f} km/h, "
          f"planner p50 {r['wall']['latency_ms_p50']:.2f} ms -> {path}")
    if args.render is not None:
        print(f"rendered {args.render}", file=sys.stderr)
    return EXIT_PLANNER_UNAVAILABLE if r["outcome"] == "planner_unavailable" else 0
