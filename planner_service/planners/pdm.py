"""A PDM-Closed-style rule-based planner (Dauner et al., "Parting with Misconceptions about
Learning-based Vehicle Motion Planning", 2023), pure numpy: what many users pick instead of a
learned planner.

Every tick, as a visible pipeline (all arrays in the ego frame of the scene, metres, seconds):
  1. forecast: every other vehicle and pedestrian at constant velocity; red / yellow lights
     as static boxes,
  2. propose: centrelines = the route shifted by each lateral offset (blended in over
     `offset_ramp_m`), times IDM speed profiles at several target speeds (fractions of the
     speed limit, capped by the route's curvature), plus one braking proposal,
  3. simulate: the ego along each centreline with IDM against the leader on that centreline
     (the nearest forecast box that occupies it), inside the ego's accel / brake limits,
  4. score: (no at-fault collision) x (drivable area) x weighted mean of progress,
     time-to-collision and comfort (PDM's 5 / 5 / 2 weights),
  5. fall back: if no proposal survives the multipliers, brake,
  6. select: the best proposal; its pose `aim_time_s` ahead is the Target, its speed
     `speed_lookahead_s` ahead the target speed.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from planner_service import kinematics
from planner_service.geometry import boxes_overlap
from planner_service.planners import register
from planner_service.planners.base import Planner
from planner_service.planners.options import OptionSet, from_dataclasses
from planner_service.planners.search.selection import SearchTrace
from planner_service.wire import Scene, Target, col


@dataclass(frozen=True)
class PDMConfig:
    speed_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)  # IDM target speeds / speed limit (PDM-Closed)
    lateral_offsets_m: tuple[float, ...] = (-1.0, 0.0, 1.0)  # centreline shifts (PDM-Closed: +-1 m)
    horizon_s: float = 4.0  # PDM-Closed: 4 s
    step_s: float = 0.2  # simulation step
    idm_accel_mps2: float = 2.0  # IDM maximum acceleration a
    idm_decel_mps2: float = 3.0  # IDM comfortable deceleration b
    idm_headway_s: float = 1.0  # IDM time headway T
    idm_min_gap_m: float = 2.0  # IDM jam distance s0
    max_accel_mps2: float = kinematics.MAX_ACCEL_MPS2  # the ego's limits
    max_brake_mps2: float = kinematics.MAX_BRAKE_MPS2
    lat_accel_mps2: float = 3.0  # curvature speed cap
    offset_ramp_m: float = 12.0  # a lateral offset is blended in over this distance (at least)
    behind_m: float = 0.0  # a same-direction agent whose centre is behind the ego's by this much is the one at fault
    path_margin_m: float = 0.3  # a box this close to the ego's corridor is on the path (IDM leader)
    ttc_horizons_s: tuple[float, ...] = (0.5, 1.0)  # TTC check: ego at constant velocity this far
    offroad_margin_m: float = 0.5  # ego centre this far outside every lane = not drivable
    comfort_brake_mps2: float = 4.0  # harder braking than this is uncomfortable
    min_progress_m: float = 5.0  # below this best progress, every proposal gets full progress score
    w_progress: float = 5.0  # PDM's weights
    w_ttc: float = 5.0
    w_comfort: float = 2.0
    aim_time_s: float = 0.5  # waypoint: this far ahead along the chosen path (at least 2 m)
    speed_lookahead_s: float = 0.6  # target speed: the chosen profile's speed this far ahead

    def __post_init__(self) -> None:
        if not self.speed_fractions or min(self.speed_fractions) <= 0:
            raise ValueError("speed_fractions must be > 0 (the braking proposal is always added)")
        if not self.lateral_offsets_m or self.horizon_s <= 0 or not 0 < self.step_s <= self.horizon_s:
            raise ValueError("need lateral offsets, horizon_s > 0 and 0 < step_s <= horizon_s")


DS_M = 1.0  # centreline resolution
RELEVANT_M = 10.0  # agents whose constant-velocity sweep stays this far from every path are ignored


def _near_paths(agents: np.ndarray, paths: np.ndarray, horizon_s: float, margin_m: float) -> np.ndarray:
    """bool [N]: the agent's straight sweep over horizon_s comes within margin_m of a path point."""
    if len(agents) == 0:
        return np.zeros(0, bool)
    q = paths[:, ::2, :2].reshape(-1, 2)  # every 2 m
    p0 = agents[:, :2]
    d = np.stack([np.cos(agents[:, 2]), np.sin(agents[:, 2])], 1) * agents[:, 3:4] * horizon_s  # [N, 2]
    w = q[None] - p0[:, None]  # [N, Q, 2]
    u = np.clip((w * d[:, None]).sum(-1) / np.maximum((d * d).sum(-1), 1e-9)[:, None], 0.0, 1.0)
    gap = np.hypot(*(w - u[..., None] * d[:, None]).transpose(2, 0, 1))
    reach = margin_m + 0.5 * np.hypot(agents[:, 4], agents[:, 5])
    return (gap.min(1) < reach)


def _centreline(scene: Scene, length_m: float) -> np.ndarray:
    """The route ahead from the ego, resampled every DS_M and extended straight to length_m:
    [M, 3] x, y, yaw (ego frame)."""
    r = scene.route[scene.route_mask].astype(np.float64)
    ahead = np.nonzero(r[:, 0] > 1.5)[0]  # from the first route point ahead of the ego (none behind it)
    r = r[ahead[0]:] if len(ahead) else r[:0]
    xy = np.concatenate([[[0.0, 0.0]], r[:, :2]])
    seg = np.hypot(*np.diff(xy, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-3])
    xy = xy[keep]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    if len(xy) < 2:
        xy, s = np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([0.0, 1.0])
    grid = np.arange(0.0, max(length_m, s[-1]) + DS_M, DS_M)
    x, y = np.interp(grid, s, xy[:, 0]), np.interp(grid, s, xy[:, 1])
    tail = np.arctan2(xy[-1, 1] - xy[-2, 1], xy[-1, 0] - xy[-2, 0])
    beyond = grid > s[-1]
    x[beyond] = xy[-1, 0] + np.cos(tail) * (grid[beyond] - s[-1])
    y[beyond] = xy[-1, 1] + np.sin(tail) * (grid[beyond] - s[-1])
    yaw = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    return np.stack([x, y, yaw], 1)


def _offset_paths(base: np.ndarray, offsets: np.ndarray, ramp_m: float) -> tuple[np.ndarray, np.ndarray]:
    """-> paths [O, M, 3]: base shifted left by each offset, blended in smoothly over ramp_m;
    the shift [O, M] at each point (m, left > 0)."""
    s = np.arange(len(base)) * DS_M
    w = np.clip(s / ramp_m, 0.0, 1.0)
    w = w * w * (3 - 2 * w)  # smoothstep
    nx, ny = -np.sin(base[:, 2]), np.cos(base[:, 2])
    x = base[None, :, 0] + offsets[:, None] * w * nx
    y = base[None, :, 1] + offsets[:, None] * w * ny
    yaw = np.unwrap(np.arctan2(np.gradient(y, axis=1), np.gradient(x, axis=1)), axis=1)
    return np.stack([x, y, yaw], -1), offsets[:, None] * w[None]


def _speed_cap(path: np.ndarray, lat_accel: float, ahead_m: float) -> np.ndarray:
    """[O, M]: the curvature speed cap, minimised over the next ahead_m (time to slow down)."""
    kappa = np.abs(np.gradient(path[..., 2], DS_M, axis=-1))
    kappa[:, : int(3.0 / DS_M)] = 0.0  # the join from the ego to the route is not a curve to slow for
    k = max(1, int(5.0 / DS_M))  # smooth over 5 m
    kernel = np.ones(k) / k
    kappa = np.stack([np.convolve(row, kernel, mode="same") for row in kappa])
    cap = np.sqrt(lat_accel / np.maximum(kappa, 1e-4))
    n = max(1, int(ahead_m / DS_M))
    pad = np.concatenate([cap, np.repeat(cap[:, -1:], n, 1)], 1)
    windows = np.lib.stride_tricks.sliding_window_view(pad, n, axis=1)[:, : cap.shape[1]]
    return windows.min(-1)


def _offroad_m(xy: np.ndarray, road: np.ndarray) -> np.ndarray:
    """How far [...] each point lies outside the lane of its nearest road points (<= 0 on a
    lane); road [R, 4] = x, y, yaw, lane_width. Same rule as the world model's."""
    if len(road) == 0:
        return np.zeros(xy.shape[:-1])
    flat = xy.reshape(-1, 2)
    d = ((flat[:, None, :] - road[None, :, :2]) ** 2).sum(-1)  # [P, R]
    k = min(4, len(road))
    near = np.argpartition(d, k - 1, axis=1)[:, :k]
    p = road[near]  # [P, k, 4]
    w = flat[:, None] - p[..., :2]
    lat = np.abs(-np.sin(p[..., 2]) * w[..., 0] + np.cos(p[..., 2]) * w[..., 1])
    along = np.abs(np.cos(p[..., 2]) * w[..., 0] + np.sin(p[..., 2]) * w[..., 1])
    out = lat - p[..., 3] / 2 + np.maximum(along - 2.5, 0.0)
    return out.min(-1).reshape(xy.shape[:-1])


class PDMPlanner(Planner):
    name = "pdm"

    def __init__(self, name: str = "pdm", **overrides: Any):
        for key in ("speed_fractions", "lateral_offsets_m", "ttc_horizons_s"):  # 'a/b/c' from --planner-kw
            if isinstance(overrides.get(key), str):
                overrides[key] = tuple(float(v) for v in overrides[key].split("/"))
            elif isinstance(overrides.get(key), (int, float)):
                overrides[key] = (float(overrides[key]),)
        self.name = name
        self.cfg = PDMConfig(**overrides)
        self.last_search: SearchTrace | None = None  # the last plan's proposals, for pictures
        self.last_terms: dict = {}  # their score terms

    def info(self) -> dict[str, Any]:
        return {"planner": self.name, "model": "PDM-Closed-style (rule-based)", "config": asdict(self.cfg)}

    def plan(self, scene: Scene) -> Target:
        t0 = time.perf_counter()
        c = self.cfg
        ego = scene.vehicles[0].astype(np.float64)
        L, W, v0 = float(ego[col("vehicles", "length_m")]), float(ego[col("vehicles", "width_m")]), scene.ego_speed_mps
        v_lim = max(float(ego[col("vehicles", "speed_limit_mps")]), 1.0)
        T = int(round(c.horizon_s / c.step_s))
        times = np.arange(T + 1) * c.step_s  # [T+1]
        # 1. forecast
        agents, static = self._forecast_inputs(scene)
        # 2. propose
        length = max(v_lim, v0) * c.horizon_s + 30.0
        base = _centreline(scene, length)
        offsets = np.asarray(c.lateral_offsets_m, np.float64)
        paths, self._shift = _offset_paths(base, offsets, max(c.offset_ramp_m, 1.5 * v0))
        self._base = base
        agents = agents[_near_paths(agents, paths, c.horizon_s + max(c.ttc_horizons_s, default=0.0), RELEVANT_M)]
        agent_boxes = _cv_boxes(agents, times)  # [T+1, N, 5]
        O = len(paths)
        speeds = np.array([f * v_lim for f in c.speed_fractions] + [0.0])  # the last: brake
        P = O * len(speeds)
        po = np.repeat(np.arange(O), len(speeds))  # proposal -> path
        pv = np.tile(speeds, O)  # proposal -> IDM target speed
        cap = _speed_cap(paths, c.lat_accel_mps2, max(15.0, 3.0 * v0))
        self._paths, self._po = paths, po
        # 3. simulate
        s_p, v_p, a_p = self._simulate(paths, cap, po, pv, agents, agent_boxes, times, L, W, v0)  # [P, T+1]
        poses = _poses(paths, po, s_p)  # [P, T+1, 3]
        # 4. score
        scores, terms = self._score(scene, poses, s_p, v_p, a_p, agent_boxes, agents, static, times, L, W)
        # 5. fall back / 6. select
        best = int(np.argmax(scores))
        fallback = scores[best] <= 0.0
        if fallback:  # nothing survives: the braking proposal on the unshifted path
            zero = int(np.argmin(np.abs(np.asarray(c.lateral_offsets_m))))
            best = zero * len(speeds) + len(speeds) - 1
        aim_s = s_p[best, 0] + max(v0 * c.aim_time_s, 2.0)
        (x, y, yaw), = _poses(paths, po[[best]], np.array([[aim_s]]))[0]
        speed = 0.0 if fallback else float(np.interp(c.speed_lookahead_s, times, v_p[best]))
        plan_t = np.arange(1, int(c.horizon_s / 0.5) + 1) * 0.5
        plan = np.stack([np.interp(plan_t, times, poses[best, :, k]) for k in range(3)]
                        + [np.interp(plan_t, times, v_p[best])], 1)
        target = Target(scene.run_id, scene.seq, float(x), float(y), float(yaw), max(speed, 0.0), mode=best,
                        mode_values=scores.astype(np.float32), plan=plan.astype(np.float32))
        # for pictures, in process only (not on the wire): every proposal, the forecast
        roll = np.concatenate([poses[best, :, None, :2], agent_boxes[..., :2]], 1)[None]  # [1, T+1, 1+N, 2], ego first
        self.last_search = SearchTrace(scene.seq, np.concatenate([poses, v_p[..., None]], -1).astype(np.float32),
                                       scores.astype(np.float32), best, roll.astype(np.float32),
                                       np.ones(1 + len(agents), bool))
        self.last_terms = dict(terms, fallback=bool(fallback))
        target.compute_ms = (time.perf_counter() - t0) * 1e3
        return target

    def _forecast_inputs(self, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
        """-> agents [N, 6] (x, y, yaw, speed, length, width; vehicles but the ego, then
        pedestrians) and static boxes [S, 5] (red or yellow lights)."""
        m = scene.vehicles_mask.copy()
        m[0] = False
        veh = scene.vehicles[m][:, :6].astype(np.float64)
        peds = scene.pedestrians[scene.pedestrians_mask][:, :6].astype(np.float64)
        agents = np.concatenate([veh, peds], 0)
        li = scene.lights[scene.lights_mask].astype(np.float64)
        red = (li[:, col("lights", "is_red")] + li[:, col("lights", "is_yellow")]) > 0.5 if len(li) else np.zeros(0, bool)
        return agents, li[red][:, :5] if len(li) else np.zeros((0, 5))

    def _simulate(self, paths, cap, po, pv, agents, agent_boxes, times, L, W, v0):
        """IDM along each proposal's path. -> arc s [P, T+1], speed [P, T+1], accel [P, T]."""
        c = self.cfg
        O, M = paths.shape[:2]
        P, T = len(po), len(times) - 1
        # where every forecast box sits on every path: arc length, and whether it blocks the corridor
        N = len(agents)
        if N:  # projected on the unshifted centreline; a shifted path's lateral offset is subtracted
            base, shift = self._base, self._shift  # [M, 3], [O, M] (offset x blend at each point)
            xy = agent_boxes[..., :2].astype(np.float32)  # [T+1, N, 2]
            d2 = ((xy[:, :, None, :] - base[None, None, :, :2].astype(np.float32)) ** 2).sum(-1)  # [T+1, N, M]
            idx = d2.argmin(-1)  # [T+1, N]
            by = base[idx, 2]
            w = xy - base[idx, :2]
            lat_base = -np.sin(by) * w[..., 0] + np.cos(by) * w[..., 1]  # signed, left > 0
            lat = np.abs(lat_base[None] - shift[:, idx])  # [O, T+1, N]
            rel = agents[None, None, :, 2] - paths[np.arange(O)[:, None, None], idx[None], 2]
            half_across = 0.5 * (np.abs(np.sin(rel)) * agents[:, 4] + np.abs(np.cos(rel)) * agents[:, 5])
            half_along = 0.5 * (np.abs(np.cos(rel)) * agents[:, 4] + np.abs(np.sin(rel)) * agents[:, 5])
            on = (lat < W / 2 + half_across + c.path_margin_m) & (idx[None] < M - 1)
            s_a = idx[None] * DS_M - half_along  # the box's near end along the path
            v_along = agents[:, 3] * np.cos(rel)
        s = np.zeros((P, T + 1))
        v = np.zeros((P, T + 1))
        a = np.zeros((P, T))
        v[:, 0] = v0
        for t in range(T):
            st, vt = s[:, t], v[:, t]
            i = np.clip((st / DS_M).astype(int), 0, M - 1)
            v_des = np.minimum(pv, cap[po, i])
            free = 1.0 - (vt / np.maximum(v_des, 0.1)) ** 4
            interact = np.zeros(P)
            if N:
                gap = s_a[po, t] - (st[:, None] + L / 2)  # [P, N]
                ahead = on[po, t] & (s_a[po, t] + half_along[po, t] > st[:, None] + L / 2)  # centre ahead of our front
                gap = np.where(ahead, gap, np.inf)
                j = gap.argmin(1)
                g = gap[np.arange(P), j]
                has = np.isfinite(g)
                dv = vt - v_along[po, t][np.arange(P), j]
                s_star = c.idm_min_gap_m + vt * c.idm_headway_s + vt * dv / (2 * math.sqrt(c.idm_accel_mps2 * c.idm_decel_mps2))
                interact = np.where(has, (np.maximum(s_star, 0.0) / np.maximum(g, 0.1)) ** 2, 0.0)
            acc = c.idm_accel_mps2 * (free - interact)
            brake = pv <= 0.0
            acc = np.where(brake, -c.idm_decel_mps2, acc)
            acc = np.clip(acc, -c.max_brake_mps2, c.max_accel_mps2)
            nv = np.maximum(vt + acc * c.step_s, 0.0)
            a[:, t] = (nv - vt) / c.step_s
            v[:, t + 1] = nv
            s[:, t + 1] = st + 0.5 * (vt + nv) * c.step_s
        return s, v, a

    def _score(self, scene, poses, s_p, v_p, a_p, agent_boxes, agents, static, times, L, W):
        c = self.cfg
        P, T1 = s_p.shape
        ego_boxes = np.concatenate([poses, np.broadcast_to([L, W], (P, T1, 2))], -1)  # [P, T+1, 5]
        # no at-fault collision (from t > 0): an other vehicle closing in from behind, or a
        # stopped ego, is not the ego's fault (PDM-Closed's rule)
        coll = self._at_fault(ego_boxes[:, 1:], agent_boxes[1:], agents, v_p[:, 1:], static)  # [P, T]
        no_coll = ~coll.any(1)
        # drivable area
        drivable = ~(self._offroad_along(scene, poses, s_p) > c.offroad_margin_m).any(1)
        # TTC: the ego held at its velocity for each horizon must not meet anybody
        ttc_ok = np.ones(P, bool)
        for h in c.ttc_horizons_s:
            fut = ego_boxes[:, 1:].copy()
            fut[..., 0] += np.cos(fut[..., 2]) * v_p[:, 1:] * h
            fut[..., 1] += np.sin(fut[..., 2]) * v_p[:, 1:] * h
            ob = _cv_boxes(agents, times[1:] + h)
            ttc_ok &= ~self._at_fault(fut, ob, agents, v_p[:, 1:], static).any(1)
        # progress along the route (the arc length travelled), relative to the best safe proposal
        prog = s_p[:, -1] - s_p[:, 0]
        safe = no_coll & drivable
        best = prog[safe].max() if safe.any() else prog.max()
        progress = np.ones(P) if best < c.min_progress_m else np.clip(prog / best, 0.0, 1.0)
        comfort = (a_p.min(1) >= -c.comfort_brake_mps2).astype(float)
        mult = (no_coll & drivable).astype(float)
        wsum = c.w_progress + c.w_ttc + c.w_comfort
        scores = mult * (c.w_progress * progress + c.w_ttc * ttc_ok + c.w_comfort * comfort) / wsum
        terms = {"no_collision": no_coll, "drivable": drivable, "ttc": ttc_ok, "progress": progress, "comfort": comfort}
        return scores, terms

    def _offroad_along(self, scene: Scene, poses: np.ndarray, s_p: np.ndarray) -> np.ndarray:
        """Offroad distance [P, T] of each proposal's poses after t = 0, read from its path's
        poses (rounded to DS_M) whose offroad distance is computed once."""
        road = scene.road[scene.road_mask][:, :4].astype(np.float64)
        paths = self._paths
        lo, hi = paths[..., :2].reshape(-1, 2).min(0) - 6.0, paths[..., :2].reshape(-1, 2).max(0) + 6.0
        road = road[((road[:, :2] >= lo) & (road[:, :2] <= hi)).all(1)]
        if len(road) == 0:
            return np.full(s_p[:, 1:].shape, np.inf)
        off = _offroad_m(paths[:, ::2, :2], road)  # [O, M / 2]: every 2 m
        i = np.clip(np.rint(s_p[:, 1:] / (2 * DS_M)).astype(int), 0, off.shape[1] - 1)
        return off[self._po[:, None], i]

    def _at_fault(self, ego_boxes: np.ndarray, agent_boxes: np.ndarray, agents: np.ndarray, ego_v: np.ndarray,
                  static: np.ndarray) -> np.ndarray:
        """ego_boxes [P, T, 5], agent_boxes [T, N, 5] -> bool [P, T]."""
        behind_m = self.cfg.behind_m
        P, T = ego_boxes.shape[:2]
        out = np.zeros((P, T), bool)
        if len(agents):
            dx = agent_boxes[None, ..., 0] - ego_boxes[..., None, 0]  # [P, T, N]
            dy = agent_boxes[None, ..., 1] - ego_boxes[..., None, 1]
            reach = 0.5 * (np.hypot(ego_boxes[..., None, 3], ego_boxes[..., None, 4])
                           + np.hypot(agent_boxes[None, ..., 3], agent_boxes[None, ..., 4]))
            p, t, n = np.nonzero((dx * dx + dy * dy <= reach * reach) & (ego_v[..., None] >= 0.1))  # candidates
            if len(p):
                e, a = ego_boxes[p, t], agent_boxes[t, n]
                hit = boxes_overlap(e, a)
                # an agent closing in from behind, heading the same way, is not the ego's fault
                ahead = np.cos(e[:, 2]) * dx[p, t, n] + np.sin(e[:, 2]) * dy[p, t, n]
                rel = np.abs((a[:, 2] - e[:, 2] + math.pi) % (2 * math.pi) - math.pi)
                hit &= ~((ahead < behind_m) & (rel < math.pi / 4))
                out[p[hit], t[hit]] = True
        if len(static):
            out |= (boxes_overlap(ego_boxes[:, :, None], static[None, None]) & (ego_v[..., None] >= 0.1)).any(-1)
        return out


def _cv_boxes(agents: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Constant-velocity boxes [T, N, 5] (x, y, yaw, length, width) at each time [T]."""
    t = times[:, None]
    x = agents[None, :, 0] + agents[None, :, 3] * np.cos(agents[None, :, 2]) * t
    y = agents[None, :, 1] + agents[None, :, 3] * np.sin(agents[None, :, 2]) * t
    shape = x.shape
    return np.stack([x, y, np.broadcast_to(agents[:, 2], shape), np.broadcast_to(agents[:, 4], shape),
                     np.broadcast_to(agents[:, 5], shape)], -1)


def _poses(paths: np.ndarray, po: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Poses [P, T, 3] at arc lengths s [P, T] along path po[p] of paths [O, M, 3]."""
    M = paths.shape[1]
    u = np.clip(s / DS_M, 0.0, M - 1.001)
    i = u.astype(int)
    f = (u - i)[..., None]
    p = paths[po]  # [P, M, 3]
    a = np.take_along_axis(p, i[..., None].repeat(3, -1), 1)
    b = np.take_along_axis(p, (i + 1)[..., None].repeat(3, -1), 1)
    return a + f * (b - a)


PDM_RANGES = {"horizon_s": (0, None, True), "step_s": (0, None, True), "speed_fractions": (0, None, True)}
"""--planner-kw bounds (PDMConfig.__post_init__ checks the same and step_s <= horizon_s)."""


def _pdm_options() -> OptionSet:
    opts = from_dataclasses(PDMConfig, ranges=PDM_RANGES, sep="/")  # lists as 'a/b/c', as PDMPlanner reads them
    return OptionSet(opts, lambda kw: PDMConfig(**{k: tuple(map(float, v.split("/"))) if opts[k].kind == "floats"
                                                   else v for k, v in kw.items()}))


@register("pdm", options=_pdm_options)
def _pdm(**kw: Any) -> Planner:
    return PDMPlanner(**kw)
