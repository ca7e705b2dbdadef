"""Rule-based drivers (numpy only): the paper's autopilot and its randomised data policy.

Autopilot (reference §7.1), every tick:
  1. aim at the route point about 0.5 s ahead; target speed = the speed limit (capped by the
     curvature of the route ahead),
  2. extrapolate every other vehicle at constant velocity and the ego along its route,
     accelerating to the target speed (the reference holds the target speed from the start,
     which from standstill puts the ego far ahead of where it can be), every 0.1 s up to the look-ahead (`junction_lookahead_s` near a junction,
     `lookahead_s` elsewhere); if the ego's front half-box (width x `bbox_factor`; the whole
     box while the route shifts the ego sideways, i.e. a lane change) meets another box at
     the same instant: brake,
  3. a static safety box ahead of the ego: anything inside it: brake,
  4. stop points on the route as far as the scene sees, beyond the look-ahead of 2 (1 s is
     14 m at 50 km/h, short of the 32 m a comfortable stop takes): the stop line of a red or
     yellow light facing the route's way (passed on yellow when stopping before it needs more
     than `yellow_decel_mps2`, on red more than the ego's brake limit: a driver too close to
     stop goes on), and every leader, a road user in the route's corridor (the ego's width)
     moving along it or standing. Each caps the target speed at the speed from which braking
     at `stop_decel_mps2` ends `stop_margin_m` short of the line, or `leader_gap_m` behind the
     leader at its speed along the route: the ego slows for a red light or a standing queue
     as a driver would, and 2 and 3 still brake for whatever it did not foresee.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from planner_service import kinematics
from planner_service.geometry import boxes_overlap
from planner_service.planners import register
from planner_service.planners.base import Planner
from planner_service.wire import PEDESTRIAN_COLUMNS, Scene, Target, col, cols

LAT_ACCEL_MPS2 = 3.0  # comfortable lateral acceleration for the curve speed cap
FAST_ROAD_MPS = 25.0  # 90 km/h: the ego's lane, or a lane of the route within FAST_ROAD_AHEAD_M, this fast
FAST_ROAD_AHEAD_M = 30.0  # makes a fast road (the suite's roads are at most 80 km/h)
CURVE_BASELINE_M = 10.0  # the curvature cap's baseline: at least this long,
CURVE_BASELINE_S = 2.0  # and as long as 2 s of driving
MEDIAN_POINTS = 9  # route points (2 m apart) of the heading's median filter
ACCEL_MPS2 = kinematics.MAX_ACCEL_MPS2  # the ego's acceleration limit, for the extrapolation
BRAKE_MPS2 = kinematics.MAX_BRAKE_MPS2  # the ego's brake limit: a red light is run only when it cannot stop
STOP_LAG_MPS = 2.0  # the PID stage (P gain 1.2 /s) runs ~2.5 m/s above a 3 m/s^2 braking profile: aim this much lower
ALIGNED_COS = math.cos(math.radians(45.0))  # a light or leader within 45 degrees of the route's heading faces its way
STANDING_MPS = 1.0  # a road user this slow in the route's corridor is a stop point, whatever its heading
# columns of the other agents: vehicles, then pedestrians (whose columns are the vehicles' first six)
X, Y, YAW, SPEED, LENGTH, WIDTH = cols("vehicles", *PEDESTRIAN_COLUMNS)
BOX = cols("vehicles", "x_m", "y_m", "yaw_rad", "length_m", "width_m")


@dataclass(frozen=True)
class AutopilotConfig:
    junction_lookahead_s: float = 3.0  # reference: 'normal' behaviour, extrapolation_seconds 3.0
    lookahead_s: float = 1.0  # reference: 20 frames (1 s) outside junctions
    bbox_factor: float = 1.0
    target_speed_factor: float = 1.0
    aim_time_s: float = 0.5
    step_s: float = 0.1
    junction_near_m: float = 10.0
    action_noise: float = 0.0  # std of the noise on the target (m lateral, m/s speed) x 10
    stop_decel_mps2: float = 3.0  # comfortable braking for a red light or a leader on the route
    stop_margin_m: float = 2.0  # the ego's front stops about this far short of a red light's stop line
    leader_gap_m: float = 4.5  # and this far behind a standing leader: beyond the safety box (3.), 2 m + L/2 at rest
    yellow_decel_mps2: float = 4.5  # a yellow light is run when stopping before its line needs more than this

    def __post_init__(self) -> None:
        if self.junction_lookahead_s < 0 or self.lookahead_s < 0 or self.bbox_factor <= 0:
            raise ValueError("look-aheads must be >= 0 and bbox_factor > 0")
        if self.stop_decel_mps2 <= 0 or self.yellow_decel_mps2 <= 0 or min(self.stop_margin_m, self.leader_gap_m) < 0:
            raise ValueError("stop_decel_mps2 and yellow_decel_mps2 must be > 0, stop_margin_m and leader_gap_m >= 0")


def _route_arrays(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Route ahead as poses starting at the ego itself (origin): xy [N+1, 2], yaw, arc length."""
    r = scene.route[scene.route_mask].astype(np.float64)
    xy = np.concatenate([[[0.0, 0.0]], r[:, :2]])
    yaw = np.concatenate([[0.0], r[:, 2]])
    seg = np.hypot(*np.diff(xy, axis=0).T)
    return xy, yaw, np.concatenate([[0.0], np.cumsum(seg)])


def _interp_route(xy: np.ndarray, yaw: np.ndarray, s: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Poses [len(d), 3] at arc lengths d along the route (clamped to its ends)."""
    x = np.interp(d, s, xy[:, 0])
    y = np.interp(d, s, xy[:, 1])
    yy = np.interp(d, s, np.unwrap(yaw))
    return np.stack([x, y, yy], 1)


def _point_curvature(yaw: np.ndarray, s: np.ndarray, look_m: float) -> float:
    """Largest heading change per metre between consecutive route points within look_m (the
    reference's cap)."""
    look = (s < look_m) & (np.arange(len(s)) > 0)  # route points only
    dyaw = np.abs(np.diff(np.unwrap(yaw[look]))) if look.sum() > 2 else np.zeros(1)
    ds = np.maximum(np.diff(s[look]), 1e-3) if look.sum() > 2 else np.ones(1)
    return float(np.max(dyaw / ds)) if len(dyaw) else 0.0


def _route_limit_ahead(scene: Scene, xy: np.ndarray, s: np.ndarray, ahead_m: float) -> float:
    """The highest speed limit (m/s) of the road points within 2 m of the route's first ahead_m
    (the lanes the route takes, e.g. the motorway an on-ramp joins); 0 without road points."""
    road = scene.road[scene.road_mask]
    pts = xy[s <= ahead_m]
    if len(road) == 0 or len(pts) == 0:
        return 0.0
    d2 = ((road[None, :, :2] - pts[:, None, :]) ** 2).sum(-1)  # [P, R]
    near = (d2 <= 4.0).any(0)
    return float(road[near, col("road", "speed_limit_mps")].max()) if near.any() else 0.0


def _route_curvature(yaw: np.ndarray, s: np.ndarray, look_m: float, baseline_m: float) -> float:
    """Largest curvature (1/m) of the route within look_m ahead: the turn of its heading over
    `baseline_m`, the heading median-filtered over MEDIAN_POINTS route points first. The filter
    drops the sideways step where the route polyline changes lanes at a junction (a heading
    spike a few points long that the ego drives as a lane change), and the baseline makes a
    kink between two long polyline segments the gentle curve it stands for (per 2 m route
    point, a 10 degree vertex of an on-ramp's shape capped the speed at 21 km/h); a real curve
    keeps its curvature (a circular arc turns baseline / radius over any baseline shorter
    than the arc)."""
    if len(yaw) < 3:
        return 0.0
    h = MEDIAN_POINTS // 2
    u = np.unwrap(yaw)
    padded = np.concatenate([np.full(h, u[0]), u, np.full(h, u[-1])])
    smooth = np.median(np.lib.stride_tricks.sliding_window_view(padded, MEDIAN_POINTS), axis=1)  # [N]
    w = min(baseline_m, float(s[-1]))
    if w < 1.0:
        return 0.0
    d = s[s <= look_m]
    turn = np.abs(np.interp(d + w, s, smooth) - np.interp(d, s, smooth))
    return float(turn.max() / w) if len(turn) else 0.0


def _lane_change(xy: np.ndarray, yaw: np.ndarray, v: float, lateral_m: float = 1.0) -> bool:
    """Does the route ahead shift the ego sideways (a lane change) rather than just curve?
    A circular arc from the ego's pose satisfies y = x tan(yaw / 2); a residual of more than
    `lateral_m` within max(20 m, 2 s) ahead means the route leaves the current lane."""
    ahead = (xy[:, 0] > 0.5) & (xy[:, 0] < max(20.0, 2.0 * v))
    if not ahead.any():
        return False
    resid = xy[ahead, 1] - xy[ahead, 0] * np.tan(np.clip(yaw[ahead], -1.4, 1.4) / 2)
    return bool(np.abs(resid).max() > lateral_m)


def _project(xy: np.ndarray, s: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length along the route [P] of the nearest route point to each of pts [P, 2] (ego
    frame), and the distance to it [P] (points beyond the route's ends are far from it)."""
    a, d = xy[:-1], np.diff(xy, axis=0)  # segments [K, 2]
    ln2 = np.maximum((d**2).sum(1), 1e-9)
    u = np.clip((((pts[:, None, :] - a[None]) * d[None]).sum(-1)) / ln2, 0.0, 1.0)  # [P, K]
    dist = np.hypot(*(a[None] + u[..., None] * d[None] - pts[:, None, :]).transpose(2, 0, 1))
    k = np.argmin(dist, 1)
    i = np.arange(len(pts))
    return s[k] + u[i, k] * np.sqrt(ln2[k]), dist[i, k]


def _braking_cap(gap_m: np.ndarray, speed_mps: np.ndarray, decel_mps2: float) -> float:
    """The speed from which braking at decel_mps2 ends at stop points gap_m ahead (m, margins
    taken off) that move along the route at speed_mps [P]; STOP_LAG_MPS lower, which the PID
    stage's lag makes up; inf without stop points."""
    if len(gap_m) == 0:
        return math.inf
    v = np.sqrt(speed_mps**2 + 2.0 * decel_mps2 * np.maximum(gap_m, 0.0))
    return float(max(np.min(v) - STOP_LAG_MPS, 0.0))


def _light_stop_m(scene: Scene, xy: np.ndarray, yaw: np.ndarray, s: np.ndarray, front_m: float,
                  c: AutopilotConfig) -> np.ndarray:
    """Distances from the ego's front to the stop lines ahead on the route that it stops at [P]:
    a light's box whose end lies on the route (within half its lane's width), facing the
    route's way. Boxes on one stop line are the links of one lane: any green one goes (the
    box does not say which link the route takes). Red or yellow stops unless stopping needs
    more than the brake limit or `yellow_decel_mps2`, as a driver goes on when too close."""
    lights = scene.lights[scene.lights_mask].astype(np.float64)
    if len(lights) == 0 or len(xy) < 2:
        return np.zeros(0)
    lx, ly, lyaw, llen, lw = (lights[:, k] for k in range(5))
    red, yellow, green = (lights[:, col("lights", k)] > 0.5 for k in ("is_red", "is_yellow", "is_green"))
    line = np.stack([lx + llen / 2 * np.cos(lyaw), ly + llen / 2 * np.sin(lyaw)], 1)  # [L, 2] the stop line's centre
    at, off = _project(xy, s, line)
    heading = np.interp(at, s, np.unwrap(yaw))
    d = at - front_m
    on = (off <= lw / 2) & (np.cos(lyaw - heading) > ALIGNED_COS) & (d >= 0.0)
    v = scene.ego_speed_mps
    stops = []
    for i in np.flatnonzero(on):
        same = on & (np.abs(at - at[i]) < 1.0)  # the links of this stop line
        if green[same].any() or not (red[same].any() or yellow[same].any()):
            continue
        need = v * v / (2.0 * max(d[i], 1e-3))  # the deceleration that stops at the line
        if need <= (BRAKE_MPS2 if red[same].any() else c.yellow_decel_mps2):
            stops.append(d[i])
    return np.asarray(stops, float)


def _leaders(scene: Scene, xy: np.ndarray, yaw: np.ndarray, s: np.ndarray, front_m: float,
             width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Leaders on the route, as far as the scene sees (OBS_RADIUS_M): other road users whose
    box meets the route's corridor (the ego's width) ahead of the ego's front, moving within
    45 degrees of the route's heading or standing. Their gaps (m, front to their nearest edge
    along the route) and speeds along the route (m/s, >= 0)."""
    m = scene.vehicles_mask.copy()
    m[0] = False
    others = scene.vehicles[m][:, : len(PEDESTRIAN_COLUMNS)].astype(np.float64)
    peds = scene.pedestrians[scene.pedestrians_mask].astype(np.float64)
    others = np.concatenate([others, peds], 0)
    if len(others) == 0 or len(xy) < 2:
        return np.zeros(0), np.zeros(0)
    at, off = _project(xy, s, others[:, [X, Y]])
    rel = others[:, YAW] - np.interp(at, s, np.unwrap(yaw))
    ca, sa = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    half_along = others[:, LENGTH] / 2 * ca + others[:, WIDTH] / 2 * sa
    half_across = others[:, LENGTH] / 2 * sa + others[:, WIDTH] / 2 * ca
    gap = at - half_along - front_m
    speed = others[:, SPEED] * np.cos(rel)
    lead = ((off <= width_m / 2 + half_across) & (at > front_m) & (at < s[-1])
            & ((np.cos(rel) > ALIGNED_COS) | (others[:, SPEED] <= STANDING_MPS)))
    return gap[lead], np.maximum(speed[lead], 0.0)


class Autopilot(Planner):
    name = "autopilot"

    def __init__(self, config: AutopilotConfig | None = None, **overrides):
        self.config = config or AutopilotConfig(**overrides)
        self.rng = np.random.default_rng(0)

    def reset(self, run_id: str, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def info(self) -> dict:
        return {"planner": self.name, "model": "rule-based", "config": asdict(self.config)}

    def _hazard(self, scene: Scene, xy: np.ndarray, yaw: np.ndarray, s: np.ndarray, v_plan: float, horizon_s: float,
                lane_change: bool = False) -> bool:
        c = self.config
        V = scene.vehicles
        m = scene.vehicles_mask.copy()
        m[0] = False
        L, W = float(V[0, col("vehicles", "length_m")]), float(V[0, col("vehicles", "width_m")])
        others = V[m].astype(np.float64)
        peds = scene.pedestrians[scene.pedestrians_mask].astype(np.float64)
        if len(peds):  # the same first columns: x, y, yaw, speed, length, width
            others = np.concatenate([others[:, : len(PEDESTRIAN_COLUMNS)], peds], 0) if len(others) else peds
        if len(others) == 0:
            return False
        # 3. static safety box ahead (uses the current pose)
        v = scene.ego_speed_mps
        ahead = float(np.clip(((v * 3.6) / 10.0) ** 2 / 2.0 + 1.0, 2.0, 4.0))
        boxes_now = others[:, BOX]
        safety = np.array([ahead + L / 2, 0.0, 0.0, L, W])
        if boxes_overlap(safety[None], boxes_now).any():
            return True
        # 2. extrapolation
        n = int(round(horizon_s / c.step_s))
        if n <= 0:
            return False
        t = np.arange(1, n + 1) * c.step_s  # [T]
        # the ego along its route, accelerating (at most ACCEL_MPS2) from its speed to v_plan
        v0 = min(scene.ego_speed_mps, v_plan)
        t_acc = (v_plan - v0) / ACCEL_MPS2
        dist = np.where(t < t_acc, v0 * t + 0.5 * ACCEL_MPS2 * t**2, v0 * t_acc + 0.5 * ACCEL_MPS2 * t_acc**2 + v_plan * (t - t_acc))
        ego = _interp_route(xy, yaw, s, dist)
        # front half-box of the ego (centred L/4 ahead of its centre), the whole box in a lane change
        off, length = (0.0, L) if lane_change else (L / 4, L / 2)
        fx = ego[:, 0] + off * np.cos(ego[:, 2])
        fy = ego[:, 1] + off * np.sin(ego[:, 2])
        front = np.stack([fx, fy, ego[:, 2], np.full(n, length), np.full(n, W * c.bbox_factor)], 1)  # [T, 5]
        o = others[None]  # [1, N, 6], constant velocity: [T, N]
        ox = o[..., X] + o[..., SPEED] * np.cos(o[..., YAW]) * t[:, None]
        oy = o[..., Y] + o[..., SPEED] * np.sin(o[..., YAW]) * t[:, None]
        ob = np.stack([ox, oy] + [np.broadcast_to(o[..., k], ox.shape) for k in (YAW, LENGTH, WIDTH)], -1)
        return bool(boxes_overlap(front[:, None, :], ob).any())

    def plan(self, scene: Scene) -> Target:
        c = self.config
        xy, yaw, s = _route_arrays(scene)
        v = scene.ego_speed_mps
        if len(xy) < 3:
            return Target(scene.run_id, scene.seq, 1.0, 0.0, 0.0, 0.0)
        v_lim = float(scene.vehicles[0, col("vehicles", "speed_limit_mps")]) * c.target_speed_factor
        # 1. curvature cap over the distance needed to slow down comfortably: per route point as
        # the reference, or on a fast road from the smoothed heading (_route_curvature)
        look_m = max(v * 3.0, 15.0)
        if max(v_lim, _route_limit_ahead(scene, xy, s, FAST_ROAD_AHEAD_M)) >= FAST_ROAD_MPS:
            kappa = _route_curvature(yaw, s, look_m, max(CURVE_BASELINE_M, v * CURVE_BASELINE_S))
        else:
            kappa = _point_curvature(yaw, s, look_m)
        v_target = min(v_lim, math.sqrt(LAT_ACCEL_MPS2 / kappa) if kappa > 1e-4 else v_lim)
        # junction near?
        road = scene.road[scene.road_mask]
        jn = road[road[:, col("road", "in_junction")] > 0.5]
        near_junction = bool(((np.hypot(jn[:, 0], jn[:, 1]) < c.junction_near_m + v) & (jn[:, 0] > -5.0)).any())
        horizon = c.junction_lookahead_s if near_junction else min(c.lookahead_s, c.junction_lookahead_s)
        brake = self._hazard(scene, xy, yaw, s, max(v_target, 0.0), horizon, _lane_change(xy, yaw, v))
        # 4. stop points as far as the scene sees, beyond the stopping distance: red / yellow lights, leaders
        front = float(scene.vehicles[0, col("vehicles", "length_m")]) / 2
        width = float(scene.vehicles[0, col("vehicles", "width_m")])
        gaps, speeds = _leaders(scene, xy, yaw, s, front, width)
        lines = _light_stop_m(scene, xy, yaw, s, front, c)
        cap = _braking_cap(np.concatenate([gaps - c.leader_gap_m, lines - c.stop_margin_m]),
                           np.concatenate([speeds, np.zeros(len(lines))]), c.stop_decel_mps2)
        speed = 0.0 if brake else min(v_target, cap)
        aim = _interp_route(xy, yaw, s, np.array([max(v * c.aim_time_s, 2.0)]))[0]
        yaw_t = (aim[2] + math.pi) % (2 * math.pi) - math.pi
        x_t, y_t = float(aim[0]), float(aim[1])
        if c.action_noise > 0:
            y_t += float(self.rng.normal(0.0, 10 * c.action_noise))
            speed = max(0.0, speed + float(self.rng.normal(0.0, 10 * c.action_noise)))
        return Target(scene.run_id, scene.seq, x_t, y_t, yaw_t, speed, mode=int(brake))


@register("autopilot")
def _autopilot(**kw) -> Planner:
    return Autopilot(**kw)


class DataPolicy(Autopilot):
    """The autopilot with its look-ahead drawn from U[0.055, 3.055) s and its box factor from
    {1, 3} per episode, plus small action noise (reference §7.2–7.3)."""

    name = "data_policy"

    def __init__(self, **overrides):
        super().__init__(AutopilotConfig(action_noise=0.01, **overrides))

    def reset(self, run_id: str, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        la = float(self.rng.uniform(0.0, 3.0) + 0.055)
        self.config = replace(self.config, junction_lookahead_s=la, lookahead_s=min(1.0, la),
                              bbox_factor=float(self.rng.choice([1.0, 3.0])), action_noise=0.01)


@register("data_policy")
def _data_policy(**kw) -> Planner:
    return DataPolicy(**kw)
