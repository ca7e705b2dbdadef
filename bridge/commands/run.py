"""`p2dbm run`: one episode, headless, written to OUT/episode.json.

    p2dbm run --scenario onramp_short --seed 0 --planner autopilot --inproc --out runs/x [--render x.gif]
    p2dbm run --net my.net.xml --from E1 --to E9 --planner autopilot --inproc --out runs/byo
    p2dbm run --sumocfg city.sumocfg --from E1 --to E9 --planner autopilot --inproc   (its own demand)

Every argument is checked before SUMO or Zenoh starts (a mistake: one line, exit 2);
episode.json is written before the Zenoh session closes, so a hung peer cannot lose it.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
import tempfile
from pathlib import Path
from typing import Any

import sumo_scenarios
from bridge import client
from bridge.byo import byo_scenario
from bridge.commands.scenario import add_network_arguments
from bridge.client import RemotePlanner
from bridge.ego import EgoParams
from bridge.episode import EXIT_PLANNER_UNAVAILABLE, SUMO_PLANNER, EpisodeConfig, SumoError, run_episode, write_episode
from bridge.monitor import MonitorHook
from bridge.progress import ProgressLine
from bridge.recording import McapRecorder
from bridge.render import GifRecorder
from bridge.roadmap import RoadMap
from planner_service import planners, transport
from planner_service.arguments import float_in, int_at_least
from planner_service.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="onramp_short",
                   help="scenario name (see `p2dbm scenarios`) or a scenario folder (p2dbm scenario new)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="traffic initialisation (0-19 = benchmark)")
    p.add_argument("--planner", default="p2dbm_route", help="planner name (p2dbm_route, p2dbm, autopilot, sumo, ...)")
    p.add_argument("--inproc", action="store_true", help="run the planner in this process (no Zenoh)")
    p.add_argument("--out", type=Path, default=Path("runs/latest"), help="output folder for episode.json")
    p.add_argument("--render", type=Path, default=None, metavar="FILE.gif", help="draw a top-down animated GIF")
    p.add_argument("--time-limit", type=float_in(0, 3600), default=None, metavar="S",
                   help="override the scenario's time limit")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="checkpoint for a learned planner (in-process, or passed to a spawned `p2dbm serve`)")
    p.add_argument("--planner-kw", action="append", default=[], metavar="KEY=VALUE",
                   help="planner option, repeatable (e.g. replan_every=5): used in-process, passed to a spawned "
                        "planner, refused by an already-running one started without it; recorded in episode.json")
    p.add_argument("--quiet", action="store_true", help="no live progress line on a terminal")
    p.add_argument("--no-feedforward", action="store_true",
                   help="the PID stage ignores the plan's speed profile (an ablation; recorded in episode.json)")
    add_network_arguments(p.add_argument_group("bring your own network"))
    client.add_run_arguments(p)  # the Zenoh side adds its own flags


def _scenario(args: argparse.Namespace):
    if args.net is None and args.sumocfg is None:
        if args.from_edge or args.to_edge or args.routes:
            raise UserError("--from/--to/--routes need --net FILE.net.xml or --sumocfg (a scenario has its own route)")
        try:
            return sumo_scenarios.load(args.scenario)
        except ValueError as e:
            raise UserError(str(e)) from None

    try:
        return byo_scenario(args.net, args.from_edge, args.to_edge, args.flow_rate, args.time_limit,
                            routes=tuple(args.routes), sumocfg=args.sumocfg)
    except (ValueError, FileNotFoundError) as e:
        raise UserError(str(e)) from None


def _check_writable(path: Path, what: str, is_dir: bool = False) -> None:
    """Fail now, not after the episode: the folder exists (or can be made) and takes a file."""
    folder = path if is_dir else path.parent
    if not is_dir and path.is_dir():
        raise UserError(f"{what} {path} is a folder, expected a file name")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".p2dbm-probe-"):
            pass
    except OSError as e:
        raise UserError(f"{what} {path}: cannot write there ({e.strerror or e})") from None


def _check(args: argparse.Namespace) -> tuple[Any, Any, dict, Any]:
    """(scenario, EpisodeConfig, planner options, ClientConfig or None); UserError on any mistake."""
    scen = _scenario(args)
    try:
        # --realtime (its flags are the client's): the episode ticks on the wall clock, in-process
        # or over Zenoh (bridge/realtime.py); a tick waits for its own answer at most --deadline-ms
        cfg = EpisodeConfig(scenario=scen.name, seed=args.seed, planner=args.planner, time_limit_s=args.time_limit,
                            realtime=args.realtime, realtime_wait_s=args.deadline_ms / 1e3,
                            ego=EgoParams(accel_feedforward=not args.no_feedforward))
        kw = planners.parse_options(args.planner, args.planner_kw)
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.checkpoint is not None and not args.checkpoint.is_file():
        raise UserError(f"checkpoint {args.checkpoint} not found")
    if args.planner == SUMO_PLANNER and (kw or args.checkpoint or args.realtime):
        raise UserError("the bridge-side `sumo` driver takes no --planner-kw, --checkpoint or --realtime")
    _check_writable(args.out, "--out", is_dir=True)
    for what in ("render", "record"):
        if getattr(args, what) is not None:
            _check_writable(getattr(args, what), f"--{what}")
    zcfg = None
    if args.planner != SUMO_PLANNER and not args.inproc:
        try:
            zcfg = client.ClientConfig.from_args(args)
        except ValueError as e:
            raise UserError(str(e)) from None
        if zcfg.realtime:  # the episode keeps the wall-clock pace; each request waits for its answer
            zcfg = dataclasses.replace(zcfg, realtime=False)
        transport.check_args(args)
    return scen, cfg, kw, zcfg


@contextlib.contextmanager
def _planner(args: argparse.Namespace, kw: dict, zcfg: Any, hooks: list) -> Any:
    """The planner for this run: None for the bridge-side `sumo` driver, an in-process planner
    with --inproc, else a Zenoh client (a planner alive by that name, or a spawned one). Adds
    the live-monitoring publisher to `hooks`; closes everything after (bounded)."""
    if args.planner == SUMO_PLANNER:
        yield None
        return
    if zcfg is None:
        try:
            planner = planners.make(args.planner, **kw, **({"checkpoint": args.checkpoint} if args.checkpoint else {}))
        except (ValueError, FileNotFoundError) as e:
            raise UserError(str(e)) from None
        yield planner
        return
    with contextlib.ExitStack() as stack:
        try:
            link = client.Link(zcfg)
            stack.callback(link.close)
            planner = stack.enter_context(client.open_remote_planner(zcfg, link))
        except client.PlannerUnavailable as e:
            raise UserError(str(e)) from None
        if zcfg.monitor:
            hooks.append(MonitorHook(link.session, link.namespace))
        yield planner


def _planner_block(result: dict, planner: Any, kw: dict) -> None:
    """episode.json "planner": the instance that finished the episode (after a failover, not
    the first one), and the options it ran with."""
    block = planner.final_info() if isinstance(planner, RemotePlanner) else dict(result["config"]["planner"])
    if planner is not None and not isinstance(planner, RemotePlanner):
        block["planner_kw"] = dict(kw)
    result["config"]["planner"] = block


def main(args: argparse.Namespace) -> int:
    scen, cfg, kw, zcfg = _check(args)
    hooks: list = []
    if args.render is not None:
        hooks.append(GifRecorder(args.render, RoadMap.load(scen.net_file)))
    if args.record is not None:
        hooks.append(McapRecorder(str(args.record)))
    with _planner(args, kw, zcfg, hooks) as planner:
        for h in hooks:  # hooks that read the planner itself (the GIF draws an in-process search)
            getattr(h, "attach", lambda _p: None)(planner)
        if not args.quiet and sys.stderr.isatty():
            hooks.append(ProgressLine(stats=getattr(planner, "stats", None)))
        try:
            result = run_episode(cfg, planner, hooks, scenario=scen).to_dict()
        except SumoError as e:
            raise UserError(str(e)) from None
        _planner_block(result, planner, kw)
        try:
            path = write_episode(result, args.out)  # before the session closes
        except OSError as e:
            raise UserError(f"cannot write {args.out / 'episode.json'}: {e.strerror or e}") from None
    r = result
    if r["outcome"] == "planner_unavailable":
        print(f"p2dbm run: planner unavailable after {r['sim_time_s']:.1f} s: {r['detail']} -> {path}",
              file=sys.stderr)
        return EXIT_PLANNER_UNAVAILABLE
    print(f"{r['scenario']} seed {r['seed']} planner {r['planner']}: {r['outcome'].upper()} ({r['detail']}) "
          f"after {r['sim_time_s']:.1f} s, {r['distance_m']:.0f} m, mean {r['mean_speed_mps'] * 3.6:.0f} km/h, "
          f"planner p50 {r['wall']['latency_ms_p50']:.2f} ms -> {path}")
    rt = r["wall"]["planner_stats"].get("realtime")
    if rt:
        print(f"realtime: {rt['ticks']} ticks, {rt['misses']} applied an older plan, {rt['answers']} answers, "
              f"plan age p50 {rt['plan_age_s_p50']:.1f} s / max {rt['plan_age_s_max']:.1f} s, {rt['overruns']} late ticks")
    if args.render is not None:
        print(f"rendered {args.render}", file=sys.stderr)
    return 0
