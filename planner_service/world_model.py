"""Closed-loop world model of the P2DBM planner (paper IV; reference 4.3-4.4), in torch.

All rollouts advance together; state tensors are in the featurizer's frame and units (the
ego frame of the planned scene, distances and speeds / scale_m) unless a name says _m.
  veh [B, A, 7]: x, y, yaw, speed, length, width, speed_limit
  delta [B, A, 4]: one 0.5 s step (dx, dy, dyaw, dspeed) in each vehicle's own current frame

The steps the search's rollout (planners/search/rollout.py) moves vehicles with: `advance`,
`replay_step` (a t = 0 forecast replayed), `constant_velocity_step`; the judge of every new state
(`Judge`: collisions with vehicles and pedestrians, off the road, the step's reward).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from planner_service.rewards import RewardConfig  # noqa: F401 (torch-free, so options are typed without torch)
from planner_service.wire import ROAD_COLUMNS


def advance(veh: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Apply each vehicle's first predicted step. delta [B, A, 4] = (dx, dy, dyaw, dspeed) in
    the vehicle's own current frame -> the new veh [B, A, 7] (attributes kept)."""
    x, y, yaw, v = veh[..., 0], veh[..., 1], veh[..., 2], veh[..., 3]
    c, s = torch.cos(yaw), torch.sin(yaw)
    nx = x + c * delta[..., 0] - s * delta[..., 1]
    ny = y + s * delta[..., 0] + c * delta[..., 1]
    nyaw = torch.remainder(yaw + delta[..., 2] + math.pi, 2 * math.pi) - math.pi
    out = veh.clone()
    out[..., 0], out[..., 1], out[..., 2], out[..., 3] = nx, ny, nyaw, v + delta[..., 3]
    return out


def boxes_overlap(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Two-sided separating-axis test; a, b [..., 5] = (cx, cy, yaw, length, width), broadcast.
    (The reference's test was one-sided and reported false collisions: reference 8.)"""
    t = b[..., :2] - a[..., :2]
    ua = torch.stack([torch.cos(a[..., 2]), torch.sin(a[..., 2])], -1)
    ub = torch.stack([torch.cos(b[..., 2]), torch.sin(b[..., 2])], -1)
    va = torch.stack([-ua[..., 1], ua[..., 0]], -1)
    vb = torch.stack([-ub[..., 1], ub[..., 0]], -1)
    out = torch.ones(torch.broadcast_shapes(a.shape[:-1], b.shape[:-1]), dtype=torch.bool, device=a.device)
    for axis in (ua, va, ub, vb):
        dist = (t * axis).sum(-1).abs()
        ra = a[..., 3] / 2 * (ua * axis).sum(-1).abs() + a[..., 4] / 2 * (va * axis).sum(-1).abs()
        rb = b[..., 3] / 2 * (ub * axis).sum(-1).abs() + b[..., 4] / 2 * (vb * axis).sum(-1).abs()
        out = out & (dist <= ra + rb)
    return out


def lane_deviation_m(ego_xy_m: torch.Tensor, route_xy_m: torch.Tensor) -> torch.Tensor:
    """Signed distance [B] from the ego to the line through its 2 nearest route points
    (reference 4.4). ego_xy_m [B, 2]; route_xy_m [Q, 2] (fixed over the replan). 0 if Q < 2."""
    if route_xy_m.shape[0] < 2:
        return torch.zeros(ego_xy_m.shape[0], device=ego_xy_m.device)
    d = torch.cdist(ego_xy_m, route_xy_m)  # [B, Q]
    i2 = d.topk(2, dim=-1, largest=False).indices.sort(-1).values
    p, q = route_xy_m[i2[:, 0]], route_xy_m[i2[:, 1]]
    u = q - p
    u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    w = ego_xy_m - p
    return u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]


def offroad_m(ego_xy_m: torch.Tensor, road: torch.Tensor) -> torch.Tensor:
    """How far [B] the ego centre lies outside the lane of its nearest road point (<= 0 on the
    lane). road [R, >= 5] = `road_tensor` (fixed over the replan); 0 if R = 0.
    The lateral offset is measured across the point's heading (points are 4 m apart)."""
    if road.shape[0] == 0:
        return torch.zeros(ego_xy_m.shape[0], device=ego_xy_m.device)
    d = torch.cdist(ego_xy_m, road[:, :2])  # [B, R]
    near = d.topk(min(4, road.shape[0]), dim=-1, largest=False).indices  # [B, 4]
    p = road[near]  # [B, 4, 4]
    w = ego_xy_m[:, None] - p[..., :2]
    lat = (-torch.sin(p[..., 2]) * w[..., 0] + torch.cos(p[..., 2]) * w[..., 1]).abs()
    along = (torch.cos(p[..., 2]) * w[..., 0] + torch.sin(p[..., 2]) * w[..., 1]).abs()
    outside = lat - p[..., 3] / 2 + (along - 2.5).clamp_min(0.0)  # beyond the sample's stretch
    return outside.min(-1).values


def road_tensor(scene: Any) -> torch.Tensor:
    """The scene's valid road points as the reward reads them: [R, 5] = x_m, y_m, yaw_rad,
    lane_width_m, speed_limit_mps."""
    road = scene.road[scene.road_mask]
    cols = [0, 1, 2, 3, ROAD_COLUMNS.index("speed_limit_mps")]
    return torch.as_tensor(road[:, cols].astype("float32"))


def step_reward(veh: torch.Tensor, vmask: torch.Tensor, route_xy_m: torch.Tensor, scale: float,
                cfg: RewardConfig, road: torch.Tensor | None = None,
                lane_half_m: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """Reward of a new state. -> (reward [B] without the collision term, collided [B] (a
    collision, or off the road when `road` [R, >= 5] (`road_tensor`) is given), terms).
    lane_half_m [A]: every vehicle's half lane width, for cfg.lane_gap (`lane_half_widths`)."""
    m = veh[..., :6] * torch.tensor([scale, scale, 1.0, scale, scale, scale], device=veh.device)
    collided = vehicle_hits(m, vmask, cfg, lane_half_m)
    if road is not None:
        collided = collided | (offroad_m(m[:, 0, :2], road) > cfg.offroad_margin_m)
    v = m[:, 0, 3]
    if cfg.limit_from_road and road is not None and road.shape[0]:
        d = torch.cdist(m[:, 0, :2], road[:, :2])  # [B, R]
        v_lim = road[d.argmin(-1), 4].clamp_min(1.0)
    else:
        v_lim = (veh[:, 0, 6] * scale).clamp_min(1.0)
    r_speed = 1.0 - (v - v_lim).abs() / v_lim
    r_lane = 1.0 - lane_deviation_m(m[:, 0, :2], route_xy_m).abs() / cfg.lane_norm_m
    reward = cfg.speed * r_speed + cfg.lane * r_lane
    return reward, collided, {"speed": r_speed, "lane": r_lane}


LANE_GAP_DEG = 30.0
"""lane_gap: vehicles headed within this angle of the ego (a merge or a cut-in, not a crossing)."""


def lane_half_widths(veh: torch.Tensor, road: torch.Tensor, scale: float) -> torch.Tensor:
    """[A] half the lane width at the road point nearest each vehicle of veh [A, >= 2] (scaled
    positions); road [R, >= 5] `road_tensor`; 1.75 m (a 3.5 m lane) without road points."""
    if road.shape[0] == 0:
        return torch.full(veh.shape[:1], 1.75, device=veh.device)
    xy = veh[:, :2] * scale
    near = torch.cdist(xy, road[:, :2]).argmin(-1)
    return road[near, 3] / 2


def lane_gap_hits(m: torch.Tensor, lane_half_m: torch.Tensor) -> torch.Tensor:
    """[B, A - 1] SUMO's lane-gap collision of the ego with each other vehicle (RewardConfig.
    lane_gap); m [B, A, >= 6] in metres, the ego first; lane_half_m [A] or [B, A]."""
    e, o = m[:, :1], m[:, 1:]
    front = torch.stack([e[:, 0, 0] + 0.5 * e[:, 0, 4] * torch.cos(e[:, 0, 2]),
                         e[:, 0, 1] + 0.5 * e[:, 0, 4] * torch.sin(e[:, 0, 2])], -1)  # [B, 2] the ego's front-bumper centre
    fx, fy = front[:, None, 0] - o[..., 0], front[:, None, 1] - o[..., 1]
    c, s = torch.cos(o[..., 2]), torch.sin(o[..., 2])
    along, across = c * fx + s * fy, -s * fx + c * fy  # ... in the other's frame
    half = lane_half_m[..., 1:]
    aligned = torch.cos(e[..., 2] - o[..., 2]) > math.cos(math.radians(LANE_GAP_DEG))
    overlap = (along > -0.5 * o[..., 4]) & (along - e[..., 4] < 0.5 * o[..., 4])
    return aligned & (across.abs() < half) & overlap


def vehicle_hits(m: torch.Tensor, vmask: torch.Tensor, cfg: RewardConfig,
                 lane_half_m: torch.Tensor | None = None) -> torch.Tensor:
    """[B] the ego's box overlaps another valid vehicle's; m [B, A, >= 6] states in metres
    (x, y, yaw, speed, length, width), the ego first; with cfg.lane_gap and lane_half_m [A]
    also SUMO's lane-gap rule (`lane_gap_hits`)."""
    boxes = torch.stack([m[..., 0], m[..., 1], m[..., 2], m[..., 4], m[..., 5]], -1)  # [B, A, 5]
    hit = boxes_overlap(boxes[:, :1], boxes[:, 1:])
    if cfg.lane_gap and lane_half_m is not None:
        hit = hit | lane_gap_hits(m, lane_half_m)
    return (hit & vmask[:, 1:]).any(-1)


def vehicle_hits_between(prev: torch.Tensor, veh: torch.Tensor, vmask: torch.Tensor, scale: float,
                         cfg: RewardConfig, lane_half_m: torch.Tensor | None = None) -> torch.Tensor:
    """[B] a vehicle hit at one of the cfg.veh_substeps - 1 poses strictly between the scaled
    states prev and veh [B, A, 7] (every vehicle moved linearly in position and by the shorter
    turn in heading; sizes kept); all False when veh_substeps is 1."""
    hit = torch.zeros(veh.shape[0], dtype=torch.bool, device=veh.device)
    if cfg.veh_substeps <= 1:
        return hit
    k = torch.tensor([scale, scale, 1.0, scale, scale, scale], device=veh.device)
    a, b = prev[..., :6] * k, veh[..., :6] * k
    turn = torch.remainder(b[..., 2] - a[..., 2] + math.pi, 2 * math.pi) - math.pi
    for i in range(1, cfg.veh_substeps):
        f = i / cfg.veh_substeps
        m = a + f * (b - a)
        m[..., 2] = a[..., 2] + f * turn
        m[..., 4:6] = b[..., 4:6]
        hit = hit | vehicle_hits(m, vmask, cfg, lane_half_m)
    return hit


def replay_step(prev: torch.Tensor, nxt: torch.Tensor) -> torch.Tensor:
    """Open loop: the step from pose prev to pose nxt (both [..., 4] in the vehicle's t0 frame)
    expressed in prev's frame, so that `advance` replays a fixed future exactly."""
    c, s = torch.cos(prev[..., 2]), torch.sin(prev[..., 2])
    dx, dy = nxt[..., 0] - prev[..., 0], nxt[..., 1] - prev[..., 1]
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, nxt[..., 2] - prev[..., 2], nxt[..., 3] - prev[..., 3]], -1)


def constant_velocity_step(veh: torch.Tensor, step_s: float) -> torch.Tensor:
    """Every vehicle straight ahead at its current speed for step_s seconds -> delta [B, A, 4]
    (speeds and distances in the same units: scaled speed x seconds = scaled distance)."""
    d = torch.zeros(*veh.shape[:-1], 4, dtype=veh.dtype, device=veh.device)
    d[..., 0] = veh[..., 3] * step_s
    return d


def pedestrian_hits(ego: torch.Tensor, peds_m: torch.Tensor | None, t_s: float, scale: float,
                    prev_ego: torch.Tensor | None = None, step_s: float = 0.5, substeps: int = 1,
                    margin_m: float = 0.0) -> torch.Tensor:
    """Pedestrians at constant velocity (reference 4.3) against the ego box at time t_s.
    ego [B, 7] (scaled), peds_m [P, 6] = x, y, yaw, speed, length, width (metres) -> hit [B].
    With prev_ego (the ego step_s earlier) the test also runs at `substeps` - 1 poses in
    between (linear in position and heading): a pedestrian is half a metre wide and an ego at
    10 m/s moves 5 m per 0.5 s step, so a test at the steps alone misses most crossings.
    margin_m grows every pedestrian's box on each side."""
    hit = torch.zeros(ego.shape[0], dtype=torch.bool, device=ego.device)
    if peds_m is None or len(peds_m) == 0:
        return hit
    fractions = [1.0] if prev_ego is None else [(k + 1) / substeps for k in range(substeps)]
    for f in fractions:
        e = ego if prev_ego is None or f == 1.0 else prev_ego + f * (ego - prev_ego)
        t = t_s - (1.0 - f) * step_s
        px = peds_m[:, 0] + peds_m[:, 3] * torch.cos(peds_m[:, 2]) * t
        py = peds_m[:, 1] + peds_m[:, 3] * torch.sin(peds_m[:, 2]) * t
        pb = torch.stack([px, py, peds_m[:, 2], peds_m[:, 4] + 2 * margin_m, peds_m[:, 5] + 2 * margin_m], -1)  # [P, 5]
        eb = torch.stack([e[:, 0] * scale, e[:, 1] * scale, e[:, 2], e[:, 4] * scale, e[:, 5] * scale], -1)
        hit = hit | boxes_overlap(eb[:, None], pb[None]).any(-1)
    return hit


@dataclass
class Judge:
    """The world model's verdict on rolled-out states of one planned scene: what stays fixed
    over the replan (route, road, pedestrians at t = 0) and the two questions asked of every new
    state veh [B, A, 7] at step t (its time is (t + 1) * step_s): collided, and the reward."""

    route_xy_m: torch.Tensor  # [Q, 2]
    road: torch.Tensor  # [R, 5] `road_tensor`
    peds_m: torch.Tensor | None  # [P, 6] or None
    scale: float
    step_s: float
    rc: RewardConfig
    lane_half_m: torch.Tensor | None = None  # [A] lane_gap's half lane widths, read at the first state judged

    @classmethod
    def of(cls, scene: Any, scale: float, step_s: float, rc: RewardConfig) -> "Judge":
        peds = scene.pedestrians[scene.pedestrians_mask]
        return cls(torch.as_tensor(scene.route[scene.route_mask, :2].astype("float32")),
                   road_tensor(scene),
                   torch.as_tensor(peds.astype("float32")) if len(peds) else None, scale, step_s, rc)

    def _vehicles(self, prev: torch.Tensor, veh: torch.Tensor, vmask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (the step's reward without the collision term [B], collided [B]: a vehicle hit at
        the new state or between (veh_substeps), or off the road)."""
        if self.rc.lane_gap and self.lane_half_m is None:  # the vehicles keep their lanes' widths of t = 0
            self.lane_half_m = lane_half_widths(prev[0], self.road, self.scale)
        r, coll, _ = step_reward(veh, vmask, self.route_xy_m, self.scale, self.rc, self.road, self.lane_half_m)
        return r, coll | vehicle_hits_between(prev, veh, vmask, self.scale, self.rc, self.lane_half_m)

    def _peds(self, prev: torch.Tensor, veh: torch.Tensor, t: int) -> torch.Tensor:
        return pedestrian_hits(veh[:, 0], self.peds_m, (t + 1) * self.step_s, self.scale, prev[:, 0], self.step_s,
                               self.rc.ped_substeps, self.rc.ped_margin_m)

    def collided(self, prev: torch.Tensor, veh: torch.Tensor, vmask: torch.Tensor, t: int) -> torch.Tensor:
        """[B] a collision with a vehicle or pedestrian, or the ego off the road, on the step
        from state prev to state veh (step t)."""
        return self._vehicles(prev, veh, vmask)[1] | self._peds(prev, veh, t)

    def reward(self, prev: torch.Tensor, veh: torch.Tensor, vmask: torch.Tensor, t: int) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (reward [B] without the collision term, collided [B])."""
        r, coll = self._vehicles(prev, veh, vmask)
        return r, coll | self._peds(prev, veh, t)
