"""One closed-loop episode: SUMO traffic, our kinematic ego, a planner, the outcome rules.

One tick (dt = 0.1 s) is four named steps of `_Episode`:

  observe   read the world: vehicles near the ego, pedestrians, traffic lights (world frame)
  plan      build the Scene (ego frame) and ask the planner for a Target
  act       PID stage -> kinematic bicycle -> place the ego in SUMO -> simulationStep
  judge     the outcome rules on the new state: crash, offroad, success, static (standing with
            the way ahead free), timeout

The planner is any object with `reset(run_id, seed)` and `plan(scene) -> Target` (in-process
or a remote client); `None` means the bridge-side `sumo` driver: SUMO's own driver model
drives the ego, and plan and act do nothing. The result is an `EpisodeResult`; episode.json
is its serialisation, byte-identical per seed outside its `wall` key.
"""
from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

import sumo_scenarios
from bridge import traffic
from bridge.drivers import SUMO_PLANNER, PlannerDrives, SumoDrives
from bridge.ego import EgoParams, EgoState
from bridge.realtime import LatencyDrives, RealtimeDrives
from bridge.roadmap import RoadMap, RoutePath, route_polyline
from bridge.route_score import RouteScore, stop_lines
from bridge.rules import (STATIC_SPEED_MPS, OutcomeTracker, RuleConfig, collision_geometry, ego_hits, goal_distance,
                          waiting_reason)
from bridge.scene_builder import IdTable, RawState, build_scene
from bridge.sumo_world import SumoError, SumoWorld
from planner_service.planners.base import PlannerUnavailable
from planner_service.wire import OBS_RADIUS_M, Scene, Target, cols

EXIT_PLANNER_UNAVAILABLE = 3
"""Exit code of `p2dbm run` when the episode ended with outcome planner_unavailable."""
BOX = ("x_m", "y_m", "yaw_rad", "length_m", "width_m")
VEHICLE_BOX = cols("vehicles", *BOX)
PEDESTRIAN_BOX = cols("pedestrians", *BOX)


class EpisodeHook(Protocol):
    """Optional callbacks (monitoring, recording, rendering): any subset may be defined."""

    def on_start(self, run_id: str, scenario: str, seed: int, config: dict) -> None: ...
    def on_scene(self, scene: Scene) -> None: ...
    def on_target(self, scene: Scene, target: Target) -> None: ...
    def on_end(self, result: dict) -> None: ...  # the episode.json document (EpisodeResult.to_dict())


@dataclass(frozen=True)
class EpisodeConfig:
    scenario: str
    seed: int
    planner: str
    dt_s: float = 0.1
    time_limit_s: float | None = None  # None: the scenario's own limit
    run_id: str = ""
    ego: EgoParams = field(default_factory=EgoParams)
    realtime: bool = False
    """Tick on the wall clock; the planner plans as fast as it can (bridge/realtime.py)."""
    realtime_wait_s: float = 0.1
    """realtime: how long a tick waits for the answer to its own scene (at most 0.8 of a tick)."""
    latency_ticks: int = 0
    """Lockstep with an emulated planner latency (bridge/realtime.py LatencyDrives): the answer
    to the scene of tick t is first applied at tick t + latency_ticks; 0 = off."""

    def __post_init__(self) -> None:
        if not 0 < self.dt_s <= 0.5:
            raise ValueError("dt_s must be in (0, 0.5]")
        if self.seed < 0:
            raise ValueError("seed must be >= 0")
        if self.latency_ticks < 0 or (self.latency_ticks and self.realtime):
            raise ValueError("latency_ticks must be >= 0, and 0 with realtime")


@dataclass(frozen=True)
class WallStats:
    """Wall-clock and transport figures: the only part of a result that varies between runs."""

    latency_ms_p50: float
    latency_ms_p99: float
    planner_stats: dict[str, Any]  # the remote client's counters (misses, failovers), {} in-process
    wall_time_s: float = 0.0


@dataclass(frozen=True)
class EpisodeResult:
    """One finished episode; `to_dict()` is episode.json."""

    scenario: str
    seed: int
    planner: str
    run_id: str
    outcome: str  # one of bridge.rules.OUTCOMES
    detail: str  # one line: what decided the outcome
    sim_time_s: float  # since the ego appeared
    ticks: int
    distance_m: float
    mean_speed_mps: float
    min_goal_distance_m: float | None  # None: the episode ended before the first judged tick
    config: dict[str, Any]  # episode, ego, rules, scenario and planner info
    wall: WallStats
    crash: dict[str, Any] | None = None  # a crash: where the first road user it hit was (rules.collision_geometry)
    score: dict[str, Any] | None = None  # route scoring only: RC, IP, DS and the infractions (bridge/route_score.py)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if d["score"] is None:  # an outcome-scored episode's document is as it was before route scoring
            del d["score"]
        return d


def run_episode(cfg: EpisodeConfig, planner: Any | None, hooks: Sequence[Any] = (), scenario: Any | None = None,
                workdir: Path | None = None) -> EpisodeResult:
    """Run one episode.

    `scenario`: a `sumo_scenarios.Scenario`; loaded by name from `cfg.scenario` if None.
    Raises SumoError (clear message) if SUMO cannot start or the ego cannot be inserted.
    """
    scen = scenario if scenario is not None else sumo_scenarios.load(cfg.scenario)
    time_limit = float(cfg.time_limit_s or scen.time_limit_s)
    rules = RuleConfig(static_limit_s=scen.static_limit_s, time_limit_s=time_limit,
                       wait_limit_s=max(getattr(scen, "wait_limit_s", RuleConfig.wait_limit_s), scen.static_limit_s))
    wall0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="p2dbm-") as tmp:
        # traffic for at least the scenario's own limit: a shorter --time-limit replays the
        # same traffic (the draws depend on the duration), so a short run shows the episode's start
        route_file = traffic.write_routes(scen, cfg.seed, Path(workdir or tmp) / "routes.rou.xml",
                                          duration_s=scen.warmup_s + max(time_limit, scen.time_limit_s) + 30.0)
        roadmap = RoadMap.load(scen.net_file)
        route = route_polyline(scen.net_file, scen.ego_route, scen.ego_depart_lane, scen.ego_depart_pos_m, scen.goal_xy_m)
        world = SumoWorld(traffic.sumo_args(scen, route_file, cfg.seed))
        if planner is None:
            driver: Any = SumoDrives()
        elif cfg.realtime:
            driver = RealtimeDrives(planner, cfg.planner, cfg.ego, cfg.dt_s, min(cfg.realtime_wait_s, 0.8 * cfg.dt_s))
        elif cfg.latency_ticks:
            driver = LatencyDrives(planner, cfg.planner, cfg.ego, cfg.latency_ticks)
        else:
            driver = PlannerDrives(planner, cfg.planner, cfg.ego)
        try:
            result = _Episode(cfg, scen, rules, driver, hooks, world, roadmap, route).run()
        finally:
            getattr(driver, "close", lambda: None)()
            world.close()
    result = replace(result, wall=replace(result.wall, wall_time_s=round(time.perf_counter() - wall0, 3)))
    _call(hooks, "on_end", result.to_dict())
    return result


class _Episode:
    """One episode's state and its steps (observe, plan, act, judge); `run()` is the tick loop."""

    def __init__(self, cfg: EpisodeConfig, scen: Any, rules: RuleConfig, driver: PlannerDrives | SumoDrives,
                 hooks: Sequence[Any], world: SumoWorld, roadmap: RoadMap, route: RoutePath):
        self.cfg, self.scen, self.rules, self.driver, self.hooks = cfg, scen, rules, driver, hooks
        self.world, self.roadmap, self.route = world, roadmap, route
        self.run_id = cfg.run_id or f"{scen.name}-s{cfg.seed}-{cfg.planner}"
        self.dt_s = cfg.dt_s
        route_mode = getattr(scen, "scoring", "outcome") == "route"
        self.tracker = OutcomeTracker(rules, collisions_end=not route_mode)
        self.score = _route_score(scen, route) if route_mode else None
        self.ids = IdTable()
        self.config: dict[str, Any] = {}
        self.ego = EgoState(0.0, 0.0, 0.0, 0.0)
        self.seq = 0  # ticks since the ego appeared
        self.progress = 0  # the ego's index on the route
        self.distance_m = 0.0
        self.min_goal_m = math.inf
        self.latencies_ms: list[float] = []
        self.crash: dict[str, Any] | None = None

    @property
    def t_s(self) -> float:
        return round(self.seq * self.dt_s, 6)

    def run(self) -> EpisodeResult:
        self.start()
        raw = self.observe()
        while True:
            try:
                target = self.plan(raw)
            except PlannerUnavailable as e:
                return self.result("planner_unavailable", str(e))
            self.act(target)
            if self.driver.left_world(self.world):
                return self.result("success", "SUMO ego finished its route")
            self.seq += 1
            raw = self.observe()
            outcome = self.judge(raw)
            if outcome:
                return self.result(outcome, self.tracker.detail)

    def start(self) -> None:
        """Warm the traffic up, insert the ego, start the planner, tell the hooks."""
        scen = self.scen
        for _ in range(int(round(scen.warmup_s / self.dt_s))):
            self.world.step()
        self.world.add_ego("ego_route", scen.ego_depart_lane, scen.ego_depart_pos_m, sumo_driven=self.driver.sumo_driven)
        x, y, yaw, _ = self.world.ego_pose()
        self.ego = EgoState(x, y, yaw, 0.0)
        planner_info = self.driver.start(self.world, self.ego, self.run_id, self.cfg.seed)
        self.config = _episode_config(self.cfg, scen, self.rules, planner_info)
        _call(self.hooks, "on_start", self.run_id, scen.name, self.cfg.seed, self.config)

    def observe(self) -> RawState:
        """Read the world (world frame); the ego's row is our own state (or SUMO's, when it drives)."""
        w, p = self.world, self.cfg.ego
        veh = w.vehicles_near_ego()
        ego = self.driver.pose(w)
        if self.seq > 0:
            self.distance_m += math.hypot(ego.x_m - self.ego.x_m, ego.y_m - self.ego.y_m)
        self.ego = ego
        rows = np.stack([veh.x, veh.y, veh.yaw, veh.speed, veh.length, veh.width, veh.speed_limit], 1)  # VEHICLE_COLUMNS
        rows[0, :6] = (ego.x_m, ego.y_m, ego.yaw_rad, ego.speed_mps, p.length_m, p.width_m)
        peds = w.pedestrians_near(ego.x_m, ego.y_m, OBS_RADIUS_M)
        return RawState(t_s=self.t_s, veh_ids=veh.ids, veh=rows, pedestrians=peds, light_states=_light_rows(w, self.roadmap))

    def plan(self, raw: RawState) -> Target | None:
        """The Scene of this tick to the planner; None when SUMO drives."""
        ego, scen = self.ego, self.scen
        self.progress = self.route.project(ego.x_m, ego.y_m, self.progress)
        scene = build_scene(self.run_id, self.seq, raw, self.roadmap, self.route, self.progress, scen.goal_xy_m,
                            self.ids, scen.name, self.cfg.seed, self.dt_s)
        _call(self.hooks, "on_scene", scene)
        t0 = time.perf_counter()
        target = self.driver.plan(scene)
        if target is not None:
            self.latencies_ms.append((time.perf_counter() - t0) * 1e3)
            _call(self.hooks, "on_target", scene, target)
        return target

    def act(self, target: Target | None) -> None:
        self.driver.act(self.world, target, self.dt_s)
        self.world.step()

    def judge(self, raw: RawState) -> str | None:
        """The outcome rules on the state after the step; the outcome once decided."""
        ego = self.ego
        ego_box = raw.veh[0, VEHICLE_BOX]
        sumo = self.world.ego_collisions()
        peds = ego_hits(ego_box, raw.pedestrians[:, PEDESTRIAN_BOX])
        boxes = [raw.veh_ids[1 + i] for i in ego_hits(ego_box, raw.veh[1:, VEHICLE_BOX])] + [f"pedestrian{i}" for i in peds]
        hits = sumo + boxes
        if self.score is not None:
            self._score(raw, sumo, boxes, peds)
        if hits and self.crash is None:
            first = sorted(set(hits))[0]  # the one the outcome's detail names first
            rows = {**dict(zip(raw.veh_ids, raw.veh)), **{f"pedestrian{i}": raw.pedestrians[i] for i in peds}}
            if first in rows:
                # who saw it: SUMO (its lane-gap rule counts a cut-in as soon as the ego's front is
                # on the other's lane, with the boxes still apart sideways), our box test, or both
                self.crash = {"with": first, **collision_geometry(raw.veh[0], rows[first]),
                              "reported_by": [name for name, ids in (("sumo", sumo), ("boxes", boxes)) if first in ids]}
        gd = goal_distance(ego.x_m, ego.y_m, self.scen.goal_xy_m)
        self.min_goal_m = min(self.min_goal_m, gd)
        waiting = ""
        if ego.speed_mps <= STATIC_SPEED_MPS:  # standing: is the way ahead free? (bridge/rules.py)
            others = np.concatenate([raw.veh[1:, :6], raw.pedestrians[:, :6]])
            ids = [*raw.veh_ids[1:], *(f"pedestrian{i}" for i in range(len(raw.pedestrians)))]
            progress = self.route.project(ego.x_m, ego.y_m, self.progress)
            waiting = waiting_reason(raw.veh[0, :6], self.route.xy[progress:], others, ids,
                                     self.world.ego_next_signal(), self.rules.wait_ahead_m)
        return self.tracker.update(self.t_s, self.dt_s, ego.speed_mps, gd, hits,
                                   self.roadmap.lateral_offset(ego.x_m, ego.y_m), waiting_for=waiting,
                                   route_end_m=self.world.ego_edge_left_m(self.scen.ego_route[-1]))

    def _score(self, raw: RawState, sumo: list[str], boxes: list[str], peds: np.ndarray) -> None:
        """Route scoring's tick: progress, collisions by kind and stable id, stop lines crossed."""
        ego, w = self.ego, self.world
        names = dict(zip((f"pedestrian{i}" for i in range(len(raw.pedestrians))),
                         w.pedestrian_ids_near(ego.x_m, ego.y_m, OBS_RADIUS_M))) if len(peds) else {}
        hits = [(names.get(h, h), "pedestrian" if h in names or w.is_person(h) else "vehicle") for h in sumo + boxes]
        half = self.cfg.ego.length_m / 2
        front = (ego.x_m + half * math.cos(ego.yaw_rad), ego.y_m + half * math.sin(ego.yaw_rad))
        self.score.update(self.t_s, (ego.x_m, ego.y_m), front, ego.speed_mps, hits,
                          lambda tls, i: w.light_states([tls])[tls][i])

    def result(self, outcome: str, detail: str) -> EpisodeResult:
        t = self.t_s
        lat = self.latencies_ms
        return EpisodeResult(
            scenario=self.scen.name, seed=self.cfg.seed, planner=self.cfg.planner, run_id=self.run_id,
            outcome=outcome, detail=detail, sim_time_s=round(t, 3), ticks=self.seq,
            distance_m=round(self.distance_m, 3),
            mean_speed_mps=round(self.distance_m / t, 4) if t > 0 else 0.0,
            min_goal_distance_m=round(self.min_goal_m, 3) if math.isfinite(self.min_goal_m) else None,
            config=self.config,
            wall=WallStats(latency_ms_p50=round(_percentile(lat, 50), 4), latency_ms_p99=round(_percentile(lat, 99), 4),
                           planner_stats=self.driver.stats()),
            crash=self.crash if outcome == "crash" else None,
            score=self.score.summary(outcome) if self.score is not None else None)


def _route_score(scen: Any, route: RoutePath) -> RouteScore:
    goal = int(np.argmin(((route.xy - np.asarray(scen.goal_xy_m)) ** 2).sum(1)))
    return RouteScore(route.xy, route.s, goal, tuple(scen.ego_route), stop_lines(scen.net_file))


def _episode_config(cfg: EpisodeConfig, scen: Any, rules: RuleConfig, planner_info: dict) -> dict[str, Any]:
    """The `config` section of episode.json: everything that decided the episode."""
    episode = {k: v for k, v in asdict(cfg).items() if k != "ego" and (cfg.realtime or not k.startswith("realtime"))
               and (k != "latency_ticks" or cfg.latency_ticks)}
    return {"episode": episode, "ego": asdict(cfg.ego),
            "rules": asdict(rules), "planner": planner_info,
            "scenario": {"name": scen.name, "ego_route": list(scen.ego_route), "goal_xy_m": list(scen.goal_xy_m),
                         "warmup_s": scen.warmup_s,
                         **({"scoring": scen.scoring} if getattr(scen, "scoring", "outcome") != "outcome" else {})}}


def _call(hooks: Sequence[Any], name: str, *args: Any) -> None:
    for h in hooks:
        fn = getattr(h, name, None)
        if fn is not None:
            fn(*args)


def _percentile(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else 0.0


def _light_rows(world: SumoWorld, roadmap: RoadMap) -> np.ndarray:
    """[L, 3] red, yellow, green of each of roadmap.lights."""
    if not roadmap.lights:
        return np.zeros((0, 3))
    states = world.light_states(sorted({t for t, _ in roadmap.lights}))
    out = np.zeros((len(roadmap.lights), 3))
    for i, (tls, link) in enumerate(roadmap.lights):
        ch = states[tls][link] if link < len(states[tls]) else "r"
        out[i] = (ch in "rs", ch in "yu", ch in "gG")
    return out


def write_episode(result: EpisodeResult | Mapping[str, Any], out_dir: Path) -> Path:
    """Write episode.json atomically (a partial file never replaces a finished one)."""
    doc = result.to_dict() if isinstance(result, EpisodeResult) else dict(result)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "episode.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)
    return path


__all__ = ["EpisodeConfig", "EpisodeResult", "PlannerUnavailable", "SumoError", "WallStats", "run_episode",
           "write_episode", "SUMO_PLANNER"]
