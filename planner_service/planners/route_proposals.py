"""Route-anchored ego proposals (ours, beyond the paper; in the spirit of PDM-Closed's proposals).

Every proposal follows the ego's route centreline with a constant-acceleration speed profile
and a lateral offset that the ego reaches smoothly from where it is now. Pure numpy, ego frame
of the planned scene, metres and seconds.

  route      [Q, 2+]  x_m, y_m (, yaw_rad, lane_width_m) of the route ahead, in order
  proposals  [C, T, 4] x_m, y_m, yaw_rad, speed_mps at t = step_s, 2 step_s, ... T step_s
with C = len(accels_mps2) * len(lateral_offsets_m), accelerations varying fastest.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner_service import kinematics as kin

_FINE_DT_S = 0.1  # integration step of the speed profiles
CURVE_WINDOW_M = 20.0  # curve_lat_accel_mps2: the chords behind and ahead of a point are this long


@dataclass(frozen=True)
class ProposalConfig:
    """accels_mps2: the speed profiles (the study behind issue 7: -7 ... +3 m/s^2, the ego's
    braking and acceleration limits). lateral_offsets_m: offsets from the route centreline,
    left positive (0 = on the route; +-3.2 = a lane change to a neighbouring lane).
    The ego reaches the offset from its current offset (smoothstep) over the distance it
    covers in `lateral_time_s` at its current speed, at least `lateral_min_dist_m`: a car
    moves sideways only while it rolls."""

    accels_mps2: tuple[float, ...] = (-7.0, -4.0, -2.0, 0.0, 1.5, 3.0)
    lateral_offsets_m: tuple[float, ...] = (0.0,)
    lateral_time_s: float = 3.0
    lateral_min_dist_m: float = 10.0
    curve_lat_accel_mps2: float = 0.0
    """0 = off. Where the path bends, the speed stays within sqrt(this / curvature), reached
    in time by braking at curve_brake_mps2 (harder, down to the ego's limit, where it must).
    The curvature is the angle between the chords over CURVE_WINDOW_M of path behind and ahead
    of a point, over CURVE_WINDOW_M: a lane change's S (the on-ramps' 5 m sideways jump) bends
    the chords by at most 14 degrees and sets no cap below 15 m/s at 3 m/s^2; a roundabout's
    or a junction's bend does (ours)."""
    curve_brake_mps2: float = 3.0
    follow_gap_m: float = math.nan
    """nan = off. With the other vehicles given to route_proposals: every profile also stays
    behind the first of them whose box the path runs into (path_leader), as if it kept its
    speed along the path: at most its speed + sqrt(2 follow_decel_mps2 x the distance left to
    the point follow_gap_m behind its rear), braking at up to the ego's limit where it must.
    A constant acceleration cannot merge into a gap and stop behind the car that closes it;
    these can (the IDM proposals of PDM-Closed in spirit; ours)."""
    follow_decel_mps2: float = 3.0
    follow_headway_s: float = 0.0  # ... and this many seconds of its speed farther back (a time headway)
    track: "Tracker | None" = None
    """None: a proposal is the geometric path itself. A Tracker: the path as the ego would
    drive it (a kinematic bicycle steered towards the path's point `lookahead_s` ahead, as the
    bridge's PID stage steers towards the Target): where the route's lanes connect with a
    sideways jump, the geometric path swerves by up to 60 degrees in a few metres, which no
    car follows, and a rollout that replays it misjudges whom the ego meets (ours)."""

    def __post_init__(self) -> None:
        if not self.accels_mps2 or not self.lateral_offsets_m:
            raise ValueError("at least one acceleration and one lateral offset")
        if self.curve_lat_accel_mps2 < 0 or self.curve_brake_mps2 <= 0:
            raise ValueError("curve_lat_accel_mps2 must be >= 0 and curve_brake_mps2 > 0")
        if not (math.isnan(self.follow_gap_m) or self.follow_gap_m >= 0) or self.follow_decel_mps2 <= 0 \
                or not self.follow_headway_s >= 0:
            raise ValueError("follow_gap_m must be >= 0 (nan = off), follow_decel_mps2 positive, follow_headway_s >= 0")
        if self.lateral_time_s <= 0 or self.lateral_min_dist_m <= 0:
            raise ValueError("lateral_time_s and lateral_min_dist_m must be positive")

    @property
    def count(self) -> int:
        return len(self.accels_mps2) * len(self.lateral_offsets_m)


@dataclass(frozen=True)
class Tracker:
    """The bridge's ego and the steering half of its PID stage, from planner_service.kinematics
    (the bicycle, the steering limits, the steering command and their defaults, which
    bridge/ego.py drives the ego with): pure pursuit from the rear axle on the point
    `lookahead_s` ahead on the path (at least `min_lookahead_m` away) plus `heading_gain` x
    (kp x heading error + ki x its integral + kd x its rate), steering rate and angle limited.
    The speed follows the proposal's profile (the PID stage's acceleration feed-forward)."""

    wheelbase_m: float = kin.WHEELBASE_M
    rear_axle_to_centre_m: float = kin.REAR_AXLE_TO_CENTRE_M
    max_steer_rad: float = kin.MAX_STEER_RAD
    max_steer_rate_radps: float = kin.MAX_STEER_RATE_RADPS
    lookahead_s: float = kin.PLAN_LOOKAHEAD_S
    min_lookahead_m: float = kin.MIN_LOOKAHEAD_M
    heading_gain: float = kin.HEADING_GAIN
    heading_kp: float = kin.HEADING_KP
    heading_kd: float = kin.HEADING_KD
    heading_ki: float = kin.HEADING_KI

    def __post_init__(self) -> None:
        if min(self.wheelbase_m, self.max_steer_rad, self.max_steer_rate_radps, self.lookahead_s) <= 0:
            raise ValueError("wheelbase_m, max_steer_rad, max_steer_rate_radps and lookahead_s must be positive")


def track_path(xy: np.ndarray, heading: np.ndarray, v: np.ndarray, v0: float, dt_s: float, steps: int,
               tr: Tracker) -> tuple[np.ndarray, np.ndarray]:
    """Drive the path (fine samples xy [F', 2], heading [F'], speed v [F'] at t = dt_s, 2 dt_s,
    ...; F' >= steps + lookahead_s / dt_s) from the ego's pose (origin, heading 0, speed v0,
    wheels straight) -> the driven centre positions [steps, 2] and headings [steps]."""
    n_la = max(1, int(round(tr.lookahead_s / dt_s)))
    steering = kin.SteeringPID(tr.wheelbase_m, tr.rear_axle_to_centre_m, tr.min_lookahead_m, tr.heading_gain,
                               tr.heading_kp, tr.heading_ki, tr.heading_kd)
    x = y = yaw = steer = 0.0
    speed = float(v0)
    out_xy, out_yaw = np.zeros((steps, 2)), np.zeros(steps)
    for k in range(steps):
        i = min(k + n_la - 1, len(xy) - 1)  # the path at t_k + lookahead (index i is time (i + 1) dt)
        cy, sy = math.cos(yaw), math.sin(yaw)
        dx, dy = xy[i, 0] - x, xy[i, 1] - y
        cmd = steering.command(cy * dx + sy * dy, -sy * dx + cy * dy, float(heading[i]) - yaw, dt_s)
        steer = kin.limit_steer(steer, steer if cmd is None else cmd, dt_s, tr.max_steer_rad, tr.max_steer_rate_radps)
        v_new = float(v[k])
        x, y, yaw = kin.bicycle_move(x, y, yaw, speed, v_new, steer, dt_s, tr.wheelbase_m, tr.rear_axle_to_centre_m,
                                     wrap_yaw=False)
        speed = v_new
        out_xy[k], out_yaw[k] = (x, y), yaw
    return out_xy, out_yaw


def _polyline(route_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Route points [Q, 2] -> (points without repeats [Q', 2], arc length [Q']); a route of
    fewer than two distinct points becomes a straight line along the ego's heading."""
    pts = np.asarray(route_xy, np.float64)[:, :2]
    if len(pts) >= 2:
        keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-3])
        pts = pts[keep]
    if len(pts) < 2:
        pts = np.array([[0.0, 0.0], [200.0, 0.0]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    return pts, s


def _project(pts: np.ndarray, s: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Arc length and signed lateral offset (left +) of point p [2] on the polyline."""
    a, b = pts[:-1], pts[1:]
    ab = b - a
    L2 = np.maximum((ab ** 2).sum(1), 1e-12)
    u = np.clip(((p - a) * ab).sum(1) / L2, 0.0, 1.0)
    foot = a + u[:, None] * ab
    i = int(np.argmin(np.hypot(*(p - foot).T)))
    w = p - a[i]
    lat = (ab[i, 0] * w[1] - ab[i, 1] * w[0]) / np.sqrt(L2[i])
    return float(s[i] + u[i] * np.sqrt(L2[i])), float(lat)


def _along(pts: np.ndarray, s: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points [n, 2] and headings [n] at arc lengths q [n] (extrapolated straight past the ends)."""
    seg = np.clip(np.searchsorted(s, q, side="right") - 1, 0, len(s) - 2)
    d = pts[seg + 1] - pts[seg]
    L = np.maximum(s[seg + 1] - s[seg], 1e-9)
    u = (q - s[seg]) / L
    xy = pts[seg] + u[:, None] * d
    return xy, np.arctan2(d[:, 1], d[:, 0])


def curve_speed_cap(pts: np.ndarray, s: np.ndarray, lat_accel_mps2: float, brake_mps2: float,
                    spacing_m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """-> (arc lengths q [n] every spacing_m, the speed cap [n] m/s there): sqrt(lat_accel /
    curvature), the curvature being the angle between the chords CURVE_WINDOW_M behind and ahead
    of each point over CURVE_WINDOW_M (0 within a window of the path's ends), then lowered so
    that every later cap is reached by braking at brake_mps2."""
    q = np.arange(0.0, s[-1] + 1e-9, spacing_m)
    xy, _ = _along(pts, s, q)
    i = np.arange(len(q))
    w = int(round(CURVE_WINDOW_M / spacing_m))
    a, b = xy[np.minimum(i + w, len(q) - 1)] - xy, xy - xy[np.maximum(i - w, 0)]  # the chords ahead and behind
    turn = np.abs((np.arctan2(a[:, 1], a[:, 0]) - np.arctan2(b[:, 1], b[:, 0]) + np.pi) % (2 * np.pi) - np.pi)
    turn = np.where((np.hypot(*a.T) > 0.5 * CURVE_WINDOW_M) & (np.hypot(*b.T) > 0.5 * CURVE_WINDOW_M), turn, 0.0)
    kappa = turn / CURVE_WINDOW_M  # the chords' midpoints lie one window apart
    cap = np.sqrt(lat_accel_mps2 / np.maximum(kappa, 1e-6))
    for i in range(len(cap) - 2, -1, -1):  # brake in time for every later cap
        cap[i] = min(cap[i], math.sqrt(cap[i + 1] ** 2 + 2.0 * brake_mps2 * spacing_m))
    return q, cap


def _capped(v: np.ndarray, v0: float, s0: float, q_cap: np.ndarray, cap: np.ndarray,
            hard_mps2: float = kin.MAX_BRAKE_MPS2) -> np.ndarray:
    """The speed profile v [F] (from v0 at arc length s0) kept within the cap at the point
    reached, braking at most at hard_mps2."""
    return _within(v, v0, lambda pos, prev, step: float(np.interp(pos, q_cap, cap)), hard_mps2, s0)


def _within(v: np.ndarray, v0: float, limit: Any, hard_mps2: float, start_m: float = 0.0) -> np.ndarray:
    """The speed profile v [F] (m/s at t = 0.1, 0.2, ... s, from v0 at arc length start_m),
    each step at most limit(arc length reached, previous speed, the step's number from 1) but never
    braking harder than hard_mps2, and never below 0 (the loop of _capped and follow_leader)."""
    out = np.empty_like(v)
    prev, pos = float(v0), float(start_m)
    for k in range(len(v)):
        vk = max(0.0, min(float(v[k]), max(limit(pos, prev, k + 1), prev - hard_mps2 * _FINE_DT_S)))
        pos += 0.5 * (vk + prev) * _FINE_DT_S
        out[k], prev = vk, vk
    return out


def route_proposals(route_xy: np.ndarray, speed_mps: float, speed_limit_mps: float, steps: int, step_s: float,
                    cfg: ProposalConfig = ProposalConfig(), others: np.ndarray | None = None,
                    ego_size_m: tuple[float, float] = (4.5, 1.8)) -> np.ndarray:
    """-> proposals [C, T, 4] (see the module docstring). Speeds stay in [0, speed_limit]
    (a proposal above the limit is never wanted: the speed reward penalises it). others
    [M, 6+] (x, y, yaw, speed, length, width; ego frame) and ego_size_m (length, width) are
    read with cfg.follow_gap_m only."""
    pts, s = _polyline(route_xy)
    s0, d0 = _project(pts, s, np.zeros(2))
    v_max = max(float(speed_limit_mps), float(speed_mps), 1.0)
    sub = int(round(step_s / _FINE_DT_S))
    n_fine = steps * sub
    extra = int(round(cfg.track.lookahead_s / _FINE_DT_S)) if cfg.track else 0  # the tracker looks ahead
    t_fine = np.arange(1, n_fine + extra + 1) * _FINE_DT_S  # [F (+ extra)]
    out = np.zeros((cfg.count, steps, 4))
    lat_dist = max(speed_mps * cfg.lateral_time_s, cfg.lateral_min_dist_m)
    if cfg.curve_lat_accel_mps2 > 0:
        q_cap, cap = curve_speed_cap(pts, s, cfg.curve_lat_accel_mps2, cfg.curve_brake_mps2)
    c = 0
    follow = not math.isnan(cfg.follow_gap_m) and others is not None and len(others) > 0
    for offset in cfg.lateral_offsets_m:
        def offset_at(q: np.ndarray, offset: float = offset) -> np.ndarray:  # d0 -> offset over lat_dist (smoothstep)
            blend = np.clip((q - s0) / lat_dist, 0.0, 1.0)
            return offset + (d0 - offset) * (1.0 - blend * blend * (3.0 - 2.0 * blend))
        if follow:
            found = path_leader(pts, s, s0, offset_at, v_max * float(t_fine[-1]) + 1.0, others, ego_size_m)
        for a in cfg.accels_mps2:
            v = np.clip(speed_mps + a * t_fine, 0.0, v_max)
            if cfg.curve_lat_accel_mps2 > 0:
                v = _capped(v, speed_mps, s0, q_cap, cap)
            if follow and found is not None:
                v = follow_leader(v, speed_mps, found[0] - cfg.follow_gap_m, found[1], cfg.follow_decel_mps2,
                                  headway_s=cfg.follow_headway_s)
            v_prev = np.concatenate([[speed_mps], v[:-1]])
            q = s0 + np.cumsum(0.5 * (v + v_prev) * _FINE_DT_S)
            d = offset_at(q)
            xy, yaw = _along(pts, s, q)
            normal = np.stack([-np.sin(yaw), np.cos(yaw)], 1)
            xy = xy + normal * d[:, None]
            dd = np.diff(np.concatenate([[d0], d]))
            ds = np.diff(np.concatenate([[s0], q]))
            moving = ds > 1e-3
            heading = yaw + np.where(moving, np.arctan2(dd, np.maximum(ds, 1e-3)), 0.0)
            last = np.maximum.accumulate(np.where(moving, np.arange(len(ds)), -1))  # stopped: hold
            heading = np.where(last >= 0, heading[np.maximum(last, 0)], 0.0)  # never moved: the ego's own heading
            if cfg.track is not None:
                xy, heading = track_path(xy, heading, v, speed_mps, _FINE_DT_S, n_fine, cfg.track)
            pick = np.arange(sub - 1, steps * sub, sub)
            out[c] = np.stack([xy[pick, 0], xy[pick, 1], heading[pick], v[pick]], 1)
            c += 1
    return out


def path_leader(pts: np.ndarray, s: np.ndarray, s0: float, offset_at: Any, reach_m: float, others: np.ndarray,
                ego_size_m: tuple[float, float], spacing_m: float = 0.5) -> tuple[float, float] | None:
    """The first vehicle the path runs into: the path (polyline pts, arc lengths s, the ego at
    arc s0; offset_at(q) its sideways offset, left +, at arc lengths q) sampled every spacing_m
    up to reach_m ahead, and every other vehicle (others [M, 6+], ego frame) whose box, grown by
    the ego's half width, covers one of those samples ahead of the ego's front -> (how far the
    ego's centre may travel before its front meets that vehicle's rear: the sample nearest its
    rear minus s0 and the ego's half length, its speed along the path there, >= 0), or None."""
    ego_len, ego_wid = ego_size_m
    q = s0 + np.arange(ego_len / 2 + spacing_m, reach_m + 1e-9, spacing_m)
    xy, yaw = _along(pts, s, q)
    xy = xy + np.stack([-np.sin(yaw), np.cos(yaw)], 1) * offset_at(q)[:, None]
    best: tuple[float, float] | None = None
    for o in np.asarray(others, np.float64):
        c, sn = math.cos(o[2]), math.sin(o[2])
        dx, dy = xy[:, 0] - o[0], xy[:, 1] - o[1]
        lon, lat = c * dx + sn * dy, -sn * dx + c * dy
        inside = (lon >= -o[4] / 2) & (lon <= o[4] / 2) & (np.abs(lat) <= (o[5] + ego_wid) / 2)
        if not inside.any():
            continue
        k = int(np.argmax(inside))
        rear = float(q[k] - s0) - ego_len / 2
        if best is None or rear < best[0]:
            best = (rear, max(0.0, float(o[3]) * math.cos(float(o[2]) - float(yaw[k]))))
    return best


def follow_leader(v: np.ndarray, v0: float, stop0_m: float, lead_mps: float, decel_mps2: float,
                  hard_mps2: float = kin.MAX_BRAKE_MPS2, headway_s: float = 0.0) -> np.ndarray:
    """The speed profile v [F] (m/s at t = 0.1, 0.2, ... s, from v0) kept behind a point that
    starts stop0_m ahead and moves at lead_mps: at most lead_mps + sqrt(2 decel_mps2 x the
    distance left to it); past it (a car beside the ego to fall back
    behind), at most lead_mps - sqrt(2 decel_mps2 x the distance past), >= 0; braking at up
    to hard_mps2. headway_s: the point stays this many seconds of the leader's speed farther back."""
    def cap(pos: float, prev: float, step: int) -> float:
        left = stop0_m - headway_s * lead_mps + lead_mps * step * _FINE_DT_S - pos
        if left >= 0:
            return lead_mps + math.sqrt(2.0 * decel_mps2 * left)
        return max(0.0, lead_mps - math.sqrt(-2.0 * decel_mps2 * left))

    return _within(v, v0, cap, hard_mps2)


def trace_lane(road: np.ndarray, length_m: float = 80.0, step_max_m: float = 6.0) -> tuple[np.ndarray, bool]:
    """The centreline [n, 2] of the lane the ego is in, traced forwards through the road
    points (ego frame, metres; road [R, 8+] x, y, yaw, lane_width, in_junction, ...): from the
    lane point nearest the ego, repeatedly the nearest point ahead that lies on the current
    heading's line (within a third of a lane) with about the same heading. The trace stops at
    a junction (the lanes through it overlap) or where no point continues the lane; an empty
    array if the ego is in no lane or in a junction. -> (centreline, whether the trace stopped
    at a junction, i.e. the lane goes on through it)."""
    if len(road) == 0:
        return np.zeros((0, 2)), False
    xy, yaw, width, junction = road[:, :2].astype(np.float64), road[:, 2], road[:, 3], road[:, 4] > 0.5
    c, s = np.cos(yaw), np.sin(yaw)
    lat = -s * (0 - xy[:, 0]) + c * (0 - xy[:, 1])  # the ego's offset from each point's line
    along = c * (0 - xy[:, 0]) + s * (0 - xy[:, 1])
    dy = np.abs((yaw + np.pi) % (2 * np.pi) - np.pi)
    here = (np.abs(lat) < width / 2) & (np.abs(along) < step_max_m) & (dy < 0.6) & ~junction
    if not here.any():
        return np.zeros((0, 2)), False
    i = int(np.flatnonzero(here)[np.argmin(np.abs(along[here]) + np.abs(lat[here]))])
    p, h = xy[i] + along[i] * np.array([c[i], s[i]]), float(yaw[i])  # the lane centre beside the ego
    pts, total, at_junction = [p], 0.0, False
    while total < length_m:
        ch, sh = np.cos(h), np.sin(h)
        d = xy - p
        a = ch * d[:, 0] + sh * d[:, 1]
        lt = -sh * d[:, 0] + ch * d[:, 1]
        turn = np.abs((yaw - h + np.pi) % (2 * np.pi) - np.pi)
        ok = (a > 0.5) & (a < step_max_m) & (np.abs(lt) < width / 3) & (turn < 0.3)
        if not ok.any():
            break
        j = int(np.flatnonzero(ok)[np.argmin(a[ok])])
        if junction[j]:
            at_junction = True
            break
        total += float(np.hypot(*(xy[j] - p)))
        p, h = xy[j], float(yaw[j])
        pts.append(p)
    return np.asarray(pts), at_junction


def leaves_lane(route_xy: np.ndarray, lane_xy: np.ndarray, ahead_m: float, tol_m: float = 1.0) -> bool:
    """Does the route leave the traced lane within `ahead_m` of the lane's start (i.e. is a
    lane-keeping proposal different from following the route)? Needs a lane of >= 2 points."""
    if len(lane_xy) < 2 or len(route_xy) < 2:
        return False
    pts, s = _polyline(lane_xy)
    near = pts[s <= ahead_m]
    d = np.min(np.hypot(*(near[:, None] - np.asarray(route_xy)[None, :, :2]).transpose(2, 0, 1)), 1)
    return bool(d.max() > tol_m)


OWN_LANE_TRACE_M = 90.0  # a lane traced this far "goes on" (the scene's road points reach 100 m)


def own_lane_route(route: np.ndarray, road: np.ndarray, ahead_m: float, spacing_m: float = 2.0,
                   reach_factor: float = 2.0) -> np.ndarray | None:
    """The ego's own lane as route rows [n, 4] (x, y, yaw, width every spacing_m), where the
    route [Q, 4+] leaves it within `ahead_m` and the lane goes on, without a junction, for
    `reach_factor` x `ahead_m` (or OWN_LANE_TRACE_M): a lane change the ego may put off and
    still make. None elsewhere: the route keeps the lane, no lane is traced, the lane ends
    soon (a lane drop or an acceleration lane: a plan that keeps it to its end leaves the
    ego nowhere to go after the horizon) or enters a junction (a turn: the lane's straight
    trace is no path)."""
    lane, at_junction = trace_lane(road, length_m=100.0)
    if len(lane) < 2 or len(route) < 2 or at_junction or not leaves_lane(route, lane, ahead_m):
        return None
    if np.sum(np.hypot(*np.diff(lane, axis=0).T)) < min(reach_factor * ahead_m, OWN_LANE_TRACE_M):
        return None
    return _route_rows(lane, lane_width(road, lane), spacing_m)


def lane_width(road: np.ndarray, lane_xy: np.ndarray) -> float:
    """The width of the road point nearest the traced lane's start (road [R, 4+], metres)."""
    i = int(np.argmin(np.hypot(road[:, 0] - lane_xy[0, 0], road[:, 1] - lane_xy[0, 1])))
    return float(road[i, 3])


def _route_rows(path: np.ndarray, width: float, spacing_m: float) -> np.ndarray:
    """A centreline [n, 2] -> route rows [m, 4] (x, y, yaw, lane width) every spacing_m."""
    path, s = _polyline(path)
    xy, yaw = _along(path, s, np.arange(0.0, s[-1] + 1e-9, spacing_m))
    return np.concatenate([xy, yaw[:, None], np.full((len(xy), 1), width)], 1)
