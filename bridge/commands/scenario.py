"""`p2dbm scenario new`: a scenario folder from any SUMO network, for run / eval / collect / summarize.

    p2dbm scenario new my_ramp --net my.net.xml --from ramp --to out            # seeded flows
    p2dbm scenario new my_city --sumocfg city.sumocfg --from E1 --to E9 --out scen/my_city
    p2dbm eval --planners autopilot,sumo --scenarios scen/my_city,onramp_short --seeds 100-109 --inproc

The folder holds the network (and the route files) copied in and a scenario.toml: the ego's
shortest passenger path, its goal on the last edge's lanes near their end, the time limit from
the route's free-flow time (bridge/byo.py); the file is plain data, to edit by hand.
"""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import sumo_scenarios
from bridge.byo import byo_scenario, write_folder
from planner_service.arguments import float_in
from planner_service.errors import UserError


def add_network_arguments(g: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """--net, --from, --to, --routes, --sumocfg, --flow-rate: a route on a network of one's own
    (`p2dbm scenario new`, `p2dbm run`)."""
    g.add_argument("--net", type=Path, default=None, metavar="FILE.net.xml", help="any SUMO network")
    g.add_argument("--from", dest="from_edge", default=None, metavar="EDGE", help="ego start edge")
    g.add_argument("--to", dest="to_edge", default=None, metavar="EDGE", help="ego goal edge")
    g.add_argument("--routes", type=Path, action="append", default=[], metavar="FILE.rou.xml",
                   help="the network's own demand (repeatable); without it, seeded flows on every lane "
                        "that feeds or crosses the ego's path")
    g.add_argument("--sumocfg", type=Path, default=None, metavar="FILE.sumocfg",
                   help="a SUMO config: its net-file (unless --net) and route-files (unless --routes)")
    g.add_argument("--flow-rate", type=float_in(0, 3), default=0.5, metavar="VPS",
                   help="seeded traffic: vehicles/s per lane (default 0.5, about a saturated lane)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=("new",), help="new: write a scenario folder")
    p.add_argument("name", help="the scenario's name (letters, digits, _ and -): its folder's name")
    add_network_arguments(p)
    p.add_argument("--time-limit", type=float_in(0, 600), default=None, metavar="S",
                   help="the episode's time limit (default: twice the route's free-flow time + 20 s)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="the folder to write (default: ./NAME)")


def main(args: argparse.Namespace) -> int:
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", args.name):
        raise UserError(f"scenario name {args.name!r}: use letters, digits, _ and - (it names a folder)")
    if args.name in sumo_scenarios.names():
        raise UserError(f"{args.name!r} is a suite scenario's name; choose another")
    if args.net is None and args.sumocfg is None:
        raise UserError("give --net FILE.net.xml (or --sumocfg FILE.sumocfg) with --from EDGE --to EDGE")
    out = args.out if args.out is not None else Path(args.name)
    if (out / "scenario.toml").exists():
        raise UserError(f"{out / 'scenario.toml'} exists; remove it or choose another --out")
    try:
        scen = byo_scenario(args.net, args.from_edge, args.to_edge, args.flow_rate, args.time_limit,
                            routes=tuple(args.routes), sumocfg=args.sumocfg)
    except (ValueError, FileNotFoundError) as e:
        raise UserError(str(e)) from None
    try:
        toml = write_folder(scen, out)
        loaded = sumo_scenarios.load(str(out))  # what run / eval will read
    except OSError as e:
        raise UserError(f"cannot write {out}: {e.strerror or e}") from None
    except ValueError as e:
        raise UserError(f"{out}: {e}") from None
    print(f"{loaded.name}: {' -> '.join(loaded.ego_route)}, goal {loaded.goal_xy_m}, time limit "
          f"{loaded.time_limit_s:.0f} s, {len(loaded.flows)} seeded flows, {len(loaded.route_files)} route files "
          f"-> {toml}  (run it: p2dbm eval --scenarios {out} ...)")
    return 0
