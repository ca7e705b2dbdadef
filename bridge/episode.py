"""One closed-loop episode: SUMO traffic, our kinematic ego, a planner, the outcome rules.

Tick (dt = 0.1 s): read the world -> outcome rules -> Scene -> planner.plan -> PID stage ->
bicycle model -> place the ego in SUMO -> simulationStep. The planner is any object with
`reset(run_id, seed)` and `plan(scene) -> Target` (in-process or a remote client); `None`
means the bridge-side `sumo` driver: SUMO's own driver model drives the ego.
"""
from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, Sequence

import numpy as np

from bridge.ego import EgoParams, EgoState, PIDStage, step_bicycle
from bridge.roadmap import RoadMap, route_polyline
from bridge.rules import OutcomeTracker, RuleConfig, ego_hits, goal_distance
from bridge.scene_builder import IdTable, RawState, build_scene
from bridge.sumo_world import SumoError, SumoWorld
from planner_service.wire import Scene, Target

SUMO_PLANNER = "sumo"
EXIT_PLANNER_UNAVAILABLE = 3
"""Exit code of `p2dbm run` when the episode ended with outcome planner_unavailable."""


class PlannerUnavailable(RuntimeError):
    """The planner stopped answering (dead or hung) and no other instance could take over."""


class EpisodeHook(Protocol):
    """Optional callbacks (monitoring, recording, rendering): any subset may be defined."""

    def on_start(self, run_id: str, scenario: str, seed: int, config: dict) -> None: ...
    def on_scene(self, scene: Scene) -> None: ...
    def on_target(self, scene: Scene, target: Target) -> None: ...
    def on_end(self, result: dict) -> None: ...


@dataclass(frozen=True)
class EpisodeConfig:
    scenario: str
    seed: int
    planner: str
    dt_s: float = 0.1
    time_limit_s: float | None = None  # None: the scenario's own limit
    run_id: str = ""
    ego: EgoParams = field(default_factory=EgoParams)

    def __post_init__(self) -> None:
        if not 0 < self.dt_s <= 0.5:
            raise ValueError("dt_s must be in (0, 0.5]")
        if self.seed < 0:
            raise ValueError("seed must be >= 0")


def _call(hooks: Sequence[Any], name: str, *args: Any) -> None:
    for h in hooks:
        fn = getattr(h, name, None)
        if fn is not None:
            fn(*args)


def _percentile(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else 0.0


def run_episode(cfg: EpisodeConfig, planner: Any | None, hooks: Sequence[Any] = (), scenario: Any | None = None,
                workdir: Path | None = None) -> dict:
    """Run one episode and return its result (the content of episode.json).

    `scenario`: a `sumo_scenarios.Scenario`; loaded by name from `cfg.scenario` if None.
    Raises SumoError (clear message) if SUMO cannot start or the ego cannot be inserted.
    """
    import sumo_scenarios  # noqa: PLC0415
    from bridge import traffic  # noqa: PLC0415

    scen = scenario if scenario is not None else sumo_scenarios.load(cfg.scenario)
    time_limit = float(cfg.time_limit_s or scen.time_limit_s)
    rules = RuleConfig(static_limit_s=scen.static_limit_s, time_limit_s=time_limit)
    run_id = cfg.run_id or f"{scen.name}-s{cfg.seed}-{cfg.planner}"
    wall0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="p2dbm-") as tmp:
        route_file = traffic.write_routes(scen, cfg.seed, Path(workdir or tmp) / "routes.rou.xml",
                                          duration_s=scen.warmup_s + time_limit + 30.0)
        roadmap = RoadMap.load(scen.net_file)
        route = route_polyline(scen.net_file, scen.ego_route, scen.ego_depart_lane, scen.ego_depart_pos_m, scen.goal_xy_m)
        world = SumoWorld(traffic.sumo_args(scen, route_file, cfg.seed))
        try:
            result = _loop(cfg, scen, planner, hooks, world, roadmap, route, rules, run_id, time_limit)
        finally:
            world.close()
    result["wall"]["wall_time_s"] = round(time.perf_counter() - wall0, 3)
    _call(hooks, "on_end", result)
    return result


def _loop(cfg, scen, planner, hooks, world: SumoWorld, roadmap: RoadMap, route, rules: RuleConfig, run_id: str,
          time_limit: float) -> dict:
    dt = cfg.dt_s
    p = cfg.ego
    for _ in range(int(round(scen.warmup_s / dt))):
        world.step()
    sumo_driven = planner is None
    world.add_ego("ego_route", scen.ego_depart_lane, scen.ego_depart_pos_m, sumo_driven=sumo_driven)
    x, y, yaw, _ = world.ego_pose()
    ego = EgoState(x, y, yaw, 0.0)
    if not sumo_driven:
        world.place_ego(ego.x_m, ego.y_m, ego.yaw_rad, 0.0, p.length_m)
    pid = PIDStage(p)
    tracker = OutcomeTracker(rules)
    ids = IdTable()
    config = {"episode": {k: v for k, v in asdict(cfg).items() if k != "ego"}, "ego": asdict(p),
              "rules": asdict(rules), "scenario": {"name": scen.name, "ego_route": list(scen.ego_route),
                                                   "goal_xy_m": list(scen.goal_xy_m), "warmup_s": scen.warmup_s}}
    if planner is not None:
        planner.reset(run_id, cfg.seed)
        info = getattr(planner, "info", None)
        config["planner"] = info() if callable(info) else {"planner": cfg.planner}
    else:
        config["planner"] = {"planner": SUMO_PLANNER, "model": "SUMO Krauss + LC2013 (bridge-side)"}
    _call(hooks, "on_start", run_id, scen.name, cfg.seed, config)

    latencies: list[float] = []
    distance = 0.0
    progress = 0
    seq = 0
    t = 0.0
    outcome, detail = None, ""
    min_goal = math.inf
    while True:
        veh = world.vehicles_near_ego()
        if sumo_driven:
            x, y, yaw, v = world.ego_pose()
            ego = EgoState(x, y, yaw, v)
        rows = np.stack([veh.x, veh.y, veh.yaw, veh.speed, veh.length, veh.width, veh.speed_limit], 1)
        rows[0, :6] = (ego.x_m, ego.y_m, ego.yaw_rad, ego.speed_mps, p.length_m, p.width_m)
        peds = world.pedestrians_near(ego.x_m, ego.y_m, 50.0)
        if seq > 0:
            hits = world.ego_collisions()
            boxes = rows[1:, [0, 1, 2, 4, 5]]
            hits += [veh.ids[1 + i] for i in ego_hits(rows[0, [0, 1, 2, 4, 5]], boxes)]
            hits += [f"pedestrian{i}" for i in ego_hits(rows[0, [0, 1, 2, 4, 5]], peds[:, [0, 1, 2, 4, 5]])]
            gd = goal_distance(ego.x_m, ego.y_m, scen.goal_xy_m)
            min_goal = min(min_goal, gd)
            outcome = tracker.update(t, dt, ego.speed_mps, gd, hits, roadmap.lateral_offset(ego.x_m, ego.y_m))
            if outcome:
                detail = tracker.detail
                break
        progress = route.project(ego.x_m, ego.y_m, progress)
        lights = _light_rows(world, roadmap)
        raw = RawState(t_s=t, veh_ids=veh.ids, veh=rows, pedestrians=peds, light_states=lights)
        scene = build_scene(run_id, seq, raw, roadmap, route, progress, scen.goal_xy_m, ids, scen.name, cfg.seed, dt)
        _call(hooks, "on_scene", scene)
        if not sumo_driven:
            t0 = time.perf_counter()
            try:
                target = planner.plan(scene)
            except Exception as e:  # noqa: BLE001
                if not _is_unavailable(e):
                    raise
                outcome, detail = "planner_unavailable", str(e)
                break
            latencies.append((time.perf_counter() - t0) * 1e3)
            _call(hooks, "on_target", scene, target)
            accel, steer = pid.control(ego, target.x_m, target.y_m, target.yaw_rad, target.speed_mps, dt,
                                       has_plan=len(target.plan) > 0)
            new = step_bicycle(ego, accel, steer, dt, p)
            distance += math.hypot(new.x_m - ego.x_m, new.y_m - ego.y_m)
            ego = new
            world.place_ego(ego.x_m, ego.y_m, ego.yaw_rad, ego.speed_mps, p.length_m)
        world.step()
        if sumo_driven:
            if not world.ego_present():
                outcome, detail = "success", "SUMO ego finished its route"
                break
            nx, ny, _, _ = world.ego_pose()
            distance += math.hypot(nx - ego.x_m, ny - ego.y_m)
        seq += 1
        t = round(seq * dt, 6)

    stats = planner.stats() if planner is not None and callable(getattr(planner, "stats", None)) else {}
    result = {
        "scenario": scen.name, "seed": cfg.seed, "planner": cfg.planner, "run_id": run_id,
        "outcome": outcome, "detail": detail, "sim_time_s": round(t, 3), "ticks": seq,
        "distance_m": round(distance, 3), "mean_speed_mps": round(distance / t, 4) if t > 0 else 0.0,
        "min_goal_distance_m": round(min_goal, 3) if math.isfinite(min_goal) else None,
        "config": config,
        # wall-clock and transport figures: everything outside "wall" is deterministic per seed
        "wall": {"latency_ms_p50": round(_percentile(latencies, 50), 4),
                 "latency_ms_p99": round(_percentile(latencies, 99), 4), "planner_stats": stats},
    }
    return result


def _is_unavailable(e: BaseException) -> bool:
    """PlannerUnavailable from here or from the Zenoh client (bridge.client), by class name so
    this module does not import the client."""
    return any(k.__name__ == "PlannerUnavailable" for k in type(e).__mro__)


def _light_rows(world: SumoWorld, roadmap: RoadMap) -> np.ndarray:
    if not roadmap.lights:
        return np.zeros((0, 3))
    states = world.light_states(sorted({t for t, _ in roadmap.lights}))
    out = np.zeros((len(roadmap.lights), 3))
    for i, (tls, link) in enumerate(roadmap.lights):
        ch = states[tls][link] if link < len(states[tls]) else "r"
        out[i] = (ch in "rs", ch in "yu", ch in "gG")
    return out


def write_episode(result: dict, out_dir: Path) -> Path:
    """Write episode.json atomically (a partial file never replaces a finished one)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "episode.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)
    return path


__all__ = ["EpisodeConfig", "PlannerUnavailable", "SumoError", "run_episode", "write_episode", "SUMO_PLANNER"]
