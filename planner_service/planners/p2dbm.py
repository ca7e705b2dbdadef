"""The P2DBM closed-loop planner (paper IV; reference 4): MPC over discrete ego behaviour modes.

Every replan is five steps, the five calls of `P2DBMPlanner.search`:
  1. forecast: one pass of the model on the scene -> K modes per vehicle and P(z | x0);
     the static context (road, lights, stops, route) is projected once per replan;
  2. propose: the ego candidates (the paper: the K learned ego modes; ours, optionally:
     route-following speed profiles x lateral offsets) and, per sample, the other vehicles'
     modes drawn from P(z | x0) and held fixed; the draws are shared by every ego candidate
     (common random numbers: the comparison between candidates is not blurred by different
     draws; reference 8.11);
  3. simulate: all C*N rollouts advance together, T steps of 0.5 s; the others move by one
     named step (`reactive`: one batched model pass whose first predicted step of each
     vehicle's mode is written back, the t = 0 pass shared; `open_loop`: the t = 0 forecast
     replayed; `constant_velocity`); a learned ego mode moves like the others, a proposal
     replays its trajectory;
  4. score: discounted reward (collision, lane, speed; leaving the road counts as a
     collision, ours) on every new state;
  5. select: the candidate with the best mean return (optionally blended with its worst
     sample's, `worst_weight`, ours); its first waypoint is the Target.
With `lane_modes` (ours), where the route leaves the ego's lane, steps 1-4 run a second time
on the scene with the ego's own lane as its route (the learned modes only, the same draws of
the others' modes), and step 5 chooses among both passes' candidates.
torch is imported only when a planner is built.
"""
from __future__ import annotations

import functools
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from planner_service.planners import register
from planner_service.planners.base import Planner
from planner_service.planners.learned import CHECKPOINT_DIR, checkpoint_path
from planner_service.planners.route_proposals import (ProposalConfig, Tracker, leaves_lane, own_lane_route,
                                                      route_proposals, trace_lane)
from planner_service.wire import Scene, Target

DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "cpu_multimodal.pt"
OTHERS = ("reactive", "open_loop", "constant_velocity")


@dataclass(frozen=True)
class P2DBMConfig:
    samples: int = 8  # N samples per ego candidate (reference 4.1)
    plan_steps: int = 8  # T steps of 0.5 s (reference plan_T = 4 s)
    replan_every: int = 1  # ticks between replans (1 = every 0.1 s, as the reference)
    others: str = "reactive"  # how the other vehicles move in a rollout (see OTHERS)
    learned_modes: bool = True  # the model's K ego modes are candidates (the paper)
    proposals: bool = False  # route-following proposals are candidates (ours)
    accels_mps2: tuple[float, ...] = ProposalConfig.accels_mps2
    lateral_offsets_m: tuple[float, ...] = ProposalConfig.lateral_offsets_m
    keep_lane_accels_mps2: tuple[float, ...] = ()  # where the route changes lanes: these profiles in the current lane
    follow_accels_mps2: tuple[float, ...] = ()
    """Ours (empty = off): these profiles along the route as well, each kept behind the first
    vehicle the path runs into as if it kept its speed (ProposalConfig.follow_gap_m): merge
    into a gap and stop behind the car ahead of it, which no constant acceleration does."""
    follow_gap_m: float = 2.0  # ... how far behind that car's rear they stand
    follow_headway_s: float = 0.0  # ... plus this many seconds of that car's speed (ProposalConfig: a time headway)
    track_proposals: bool = False  # proposals as the ego would drive them (route_proposals.Tracker; ours)
    curve_lat_accel_mps2: float = 0.0  # proposals slow for bends to sqrt(this / curvature) (ProposalConfig; ours; 0 = off)
    prune_collided: bool = True  # collided rollouts leave the model's batch (exact)
    reselect_route: bool = True  # each rollout step re-selects the moved ego's route tokens (reference 4.2)
    rollout_chunk: int = 0
    """Speed, exact (ours; 0 = all rollouts in one batch): each closed-loop pass runs on chunks
    of this many rollouts, `rollout_threads` chunks at a time on Python threads, every torch op
    on one thread (the ops are small: two intra-op threads spend their time at the barriers,
    and a chunk's working set stays in cache). Every rollout's pass is its own rows' arithmetic;
    the chunks differ from one batch only in the padding of the slot lists (float rounding)."""
    rollout_threads: int = 1
    reactive_radius_m: float = 0.0
    """Approximation (ours; 0 = off, every vehicle reacts): vehicles farther than this from the
    ego at t = 0 replay their t = 0 forecast of their mode (open loop); the model is not run
    for them (their decoder, ~85 % of a pass, is skipped) but the reactive ones still see them
    at their replayed poses. Its price: tests/test_search_switches.py."""
    reach_margin_m: float = 0.0
    """Approximation (ours; 0 = off): as reactive_radius_m, for the vehicles whose t = 0
    forecast (any of its K modes) never comes within this distance of any candidate's ego plan
    at the same step: the ones the ego cannot meet within the horizon. Its price:
    tests/test_search_switches.py, benchmarks/bench_replan.py."""
    freeze_far: bool = False
    """Approximation (ours; off): with reactive_radius_m or reach_margin_m, the vehicles that
    replay their forecast are not encoded again at each rollout step either: they enter every
    layer with their keys and values of the t = 0 pass (their token; the pair terms still use
    their replayed poses), and have no slots of their own, so a step encodes the reactive
    vehicles only. Its price: tests/test_search_switches.py, benchmarks/bench_replan.py."""
    lane_modes: bool = False
    """Ours (off = the paper): where the route leaves the ego's lane ahead, the K learned ego
    modes a second time, decoded and rolled out with the ego's own lane as their route, so that
    keeping the lane (and waiting for a gap) is a candidate beside the modes that follow the
    route: 2K learned candidates there, one more forecast and twice the rollouts."""
    worst_weight: float = 0.0
    """Ours (0 = the paper's mean return): a candidate's value is (1 - w) x its mean return over
    its N samples + w x its worst sample's, so that a candidate that collides in one draw of the
    others' modes is not chosen for how fast it is in the other draws."""
    reward: Any = None  # RewardConfig; None = the paper's merge weights

    def __post_init__(self) -> None:
        if self.samples < 1 or self.plan_steps < 1 or self.replan_every < 1:
            raise ValueError("samples, plan_steps and replan_every must be >= 1")
        if self.others not in OTHERS:
            raise ValueError(f"others must be one of {', '.join(OTHERS)}, got {self.others!r}")
        if self.rollout_chunk < 0 or self.rollout_threads < 1 or self.reactive_radius_m < 0 or self.reach_margin_m < 0:
            raise ValueError("rollout_chunk, reactive_radius_m and reach_margin_m must be >= 0, rollout_threads >= 1")
        if self.freeze_far and not (self.reactive_radius_m or self.reach_margin_m):
            raise ValueError("freeze_far freezes the vehicles that replay their forecast: it needs reactive_radius_m "
                             "or reach_margin_m")
        if not (self.learned_modes or self.proposals):
            raise ValueError("at least one candidate set: learned_modes or proposals")
        if not 0.0 <= self.worst_weight <= 1.0:
            raise ValueError(f"worst_weight must be in [0, 1], got {self.worst_weight}")
        if self.lane_modes and not self.learned_modes:
            raise ValueError("lane_modes decodes the learned ego modes a second time: it needs learned_modes")
        # --planner-kw gives numbers or strings; tuples come from code
        object.__setattr__(self, "accels_mps2", _floats(self.accels_mps2))
        object.__setattr__(self, "lateral_offsets_m", _floats(self.lateral_offsets_m))
        object.__setattr__(self, "keep_lane_accels_mps2", _floats(self.keep_lane_accels_mps2))
        object.__setattr__(self, "follow_accels_mps2", _floats(self.follow_accels_mps2))
        if not (self.follow_gap_m >= 0 and self.follow_headway_s >= 0):
            raise ValueError("follow_gap_m and follow_headway_s must be >= 0")

    @property
    def follow_settings(self) -> dict[str, float]:
        """The follow profiles' ProposalConfig fields (follow_accels_mps2)."""
        return {"follow_gap_m": self.follow_gap_m, "follow_headway_s": self.follow_headway_s}

    @property
    def proposal_config(self) -> ProposalConfig:
        return ProposalConfig(self.accels_mps2, self.lateral_offsets_m, curve_lat_accel_mps2=self.curve_lat_accel_mps2,
                              track=Tracker() if self.track_proposals else None)


def _others(scene: Scene) -> tuple[np.ndarray, tuple[float, float]]:
    """The scene's other vehicles [M, 6] (x, y, yaw, speed, length, width; ego frame, metres)
    and the ego's (length, width), for the follow proposals."""
    m = scene.vehicles_mask.copy()
    m[0] = False
    return scene.vehicles[m, :6].astype(np.float64), (float(scene.vehicles[0, 4]), float(scene.vehicles[0, 5]))


def _floats(v: Any) -> tuple[float, ...]:
    if isinstance(v, (int, float)):
        return (float(v),)
    if isinstance(v, str):
        return tuple(float(x) for x in v.replace(";", ",").split(",") if x.strip())
    return tuple(float(x) for x in v)


@dataclass
class Forecast:
    """Step 1. feats: the model's input (trimmed, batch of 1); ctx: the projected static
    context; mean [A, K, H, 4] and probs [A, K] of the t = 0 pass (scaled units).
    rollout_ctx: the same context with every route point of the scene (route_xy [Q, 2],
    scaled), from which each rollout step re-selects the route tokens of the moved ego (as
    the featurizer does at t = 0; reference 4.2); None when the rollouts keep the t = 0 ones."""

    feats: dict
    ctx: Any
    mean: Any
    probs: Any
    rollout_ctx: Any = None
    route_xy: Any = None


@dataclass
class Candidates:
    """Step 2. C ego candidates x N samples = B rollouts, candidate-major (b = c * N + n).
    z [B, A]: every vehicle's mode (the ego's: its learned mode, or 0 for a proposal);
    fixed [B, T, 4] (scaled ego frame) the proposal each rollout's ego replays, with
    is_fixed [B]; plans [C, T, 4] every candidate's ego trajectory in metres (x, y, yaw, speed)."""

    z: Any
    fixed: Any
    is_fixed: Any
    plans: np.ndarray
    samples: int


@dataclass
class SearchTrace:
    """The last replan, for pictures (in process only; not part of the wire contract).
    plans [C, L, 4] every candidate's ego trajectory, values [C], best: the chosen one,
    rollouts_xy [N, T, A, 2]: every vehicle's rolled-out positions in the chosen candidate's
    N samples, rollouts_mask [A]; all in the ego frame of the planned scene, metres."""

    seq: int
    plans: np.ndarray
    values: np.ndarray
    best: int
    rollouts_xy: np.ndarray
    rollouts_mask: np.ndarray


@dataclass
class _Held:
    seq: int
    world_xy: np.ndarray  # [H+1, 2] the plan in the world frame, from the ego at planning time
    world_yaw: np.ndarray
    speed: np.ndarray
    target: Target
    values: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))


# ---- the five steps ----
def forecast(model: Any, scene: Scene, reselect_route: bool = False) -> Forecast:
    import torch

    from planner_service.model.features import featurize, to_tensors

    f = to_tensors(featurize([scene], model.fc))
    ctx = model.encode_context(f)
    pred0 = model(f, context=ctx)
    out = Forecast(f, ctx, pred0.mean[0], torch.softmax(pred0.logits[0], -1))
    q = scene.route[scene.route_mask].astype(np.float32)
    if reselect_route and len(q):
        q[:, [0, 1, 3]] /= model.fc.scale_m  # the featurizer's units (x, y, lane width)
        route = torch.as_tensor(q)[None]
        fr = dict(f, route=route, route_mask=torch.ones(1, len(q), dtype=torch.bool))
        out.rollout_ctx, out.route_xy = model.encode_context(fr), route[0, :, :2]
    return out


def route_tokens(ego: Any, route_xy: Any, fc: Any) -> Any:
    """Which route points each rolled-out ego sees, by the featurizer's rule: points ahead of
    it within the radius, every route_stride-th of the nearest, at most route_points.
    ego [B, 7] (scaled), route_xy [Q, 2] (scaled) -> valid [B, Q] bool."""
    import torch

    B, Q = ego.shape[0], route_xy.shape[0]
    c, s = torch.cos(ego[:, 2:3]), torch.sin(ego[:, 2:3])
    dx, dy = route_xy[None, :, 0] - ego[:, 0:1], route_xy[None, :, 1] - ego[:, 1:2]
    ahead_x = c * dx + s * dy
    d = torch.hypot(dx, dy)
    ahead = (ahead_x >= 0) & (d <= fc.radius_m / fc.scale_m)
    order = torch.where(ahead, d, torch.full_like(d, float("inf"))).argsort(dim=-1, stable=True)  # [B, Q]
    n = ahead.sum(-1, keepdim=True)  # [B, 1]
    picks = torch.arange(1, fc.route_points + 1) * fc.route_stride - 1  # [P]
    pos = torch.minimum(picks[None], (n - 1).clamp_min(0))  # [B, P]
    valid = torch.zeros(B, Q, dtype=torch.bool)
    valid.scatter_(1, order.gather(1, pos), True)
    return valid & (n > 0)


def propose(fc: Forecast, scene: Scene, cfg: P2DBMConfig, scale: float, step_s: float, gen: Any) -> Candidates:
    import torch

    A, K, H = fc.mean.shape[:3]
    N, T = cfg.samples, cfg.plan_steps
    L = max(T, H)  # the length of the candidates' plans (the rollout uses the first T steps)
    draws = torch.multinomial(fc.probs, N, replacement=True, generator=gen).T  # [N, A] others' modes
    v0 = scene.ego_speed_mps
    plans, ego_modes = [], []
    if cfg.learned_modes:
        ego = fc.mean[0].double().numpy()  # [K, H, 4] the ego's modes, scaled
        plans.append(np.stack([ego[..., 0] * scale, ego[..., 1] * scale, ego[..., 2], v0 + ego[..., 3] * scale], -1))
        ego_modes += list(range(K))
    n_prop = 0
    if cfg.proposals:
        route = scene.route[scene.route_mask, :2]
        limit = float(scene.vehicles[0, 6])
        prop = [route_proposals(route, v0, limit, L, step_s, cfg.proposal_config)]  # [P, L, 4] metres
        if cfg.follow_accels_mps2:  # merge into a gap, stop behind the car ahead
            others, size = _others(scene)
            follow = replace(cfg.proposal_config, accels_mps2=cfg.follow_accels_mps2, **cfg.follow_settings)
            prop.append(route_proposals(route, v0, limit, L, step_s, follow, others, size))
        if cfg.keep_lane_accels_mps2:  # the route changes lanes ahead: also hold the current lane
            lane, _ = trace_lane(scene.road[scene.road_mask])
            if leaves_lane(route, lane, max(v0 * T * step_s, 20.0)):
                keep = replace(cfg.proposal_config, accels_mps2=cfg.keep_lane_accels_mps2, lateral_offsets_m=(0.0,))
                prop.append(route_proposals(lane, v0, limit, L, step_s, keep))
        prop = np.concatenate(prop)
        n_prop = len(prop)
        if cfg.learned_modes and L > H:  # learned plans end at the model's horizon: hold the last pose
            plans[0] = np.concatenate([plans[0], np.repeat(plans[0][:, -1:], L - H, 1)], 1)
        plans.append(prop)
        ego_modes += [0] * n_prop
    C = len(ego_modes)
    z = draws.repeat(C, 1)  # [B, A]
    z[:, 0] = torch.as_tensor(ego_modes).repeat_interleave(N)
    is_fixed = torch.zeros(C, dtype=torch.bool)
    is_fixed[C - n_prop:] = True  # the proposals come last (empty slice without any)
    fixed = torch.zeros(C, T, 4)
    if n_prop:
        pt = torch.as_tensor(plans[-1], dtype=torch.float32)
        fixed[C - n_prop:] = torch.stack([pt[..., 0] / scale, pt[..., 1] / scale, pt[..., 2], pt[..., 3] / scale], -1)[:, :T]
    return Candidates(z, fixed.repeat_interleave(N, 0), is_fixed.repeat_interleave(N), np.concatenate(plans), N)


def simulate(model: Any, fc: Forecast, cand: Candidates, steps: int, others: str, step_s: float,
             judge: Any = None, cfg: P2DBMConfig = P2DBMConfig()) -> Any:
    """-> states [T, B, A, 7]: the rolled-out scene after every step (scaled ego frame).
    With a `judge`, a rollout that has collided leaves the model's batch (exact: nothing after
    its collision counts); its later states repeat its last one. cfg: the speed and
    approximation switches (rollout_chunk, rollout_threads, reactive_radius_m, reach_margin_m,
    freeze_far)."""
    import torch

    from planner_service.world_model import advance, constant_velocity_step, replay_step

    f = fc.feats
    B, A = cand.z.shape
    vmask = f["veh_mask"].expand(B, -1)
    veh = f["veh"].expand(B, -1, -1).clone()
    ai = torch.arange(A)[None].expand(B, A)
    future = fc.mean[ai, cand.z]  # [B, A, H, 4] every vehicle's t = 0 forecast of its mode
    alive = torch.ones(B, dtype=torch.bool)
    reacts = _reactive(f, fc, cand, cfg, model.fc.scale_m)  # [A] bool: these vehicles are decoded
    far = ~reacts
    frozen = None
    if cfg.freeze_far and others == "reactive" and bool(far.any()):  # ... and only these are encoded
        frozen = model.frozen_states(f, fc.ctx, reacts.nonzero()[:, 0])
    out = []
    for t in range(steps):
        if t == 0:
            delta = future[:, :, 0]  # the shared t = 0 pass
        elif others == "reactive":  # = model(rolled-out scene).mean[b, a, z[b, a], 0], only what is read
            delta = torch.zeros(B, A, 4)
            if far.any():  # the vehicles out of reach replay their forecast (reactive_radius_m, reach_margin_m)
                delta[:, far] = (replay_step(future[:, far, t - 1], future[:, far, t]) if t < future.shape[2]
                                 else constant_velocity_step(veh[:, far], step_s))
            ctx = fc.ctx if fc.rollout_ctx is None else _with_route(fc, veh[:, 0], model.fc)
            run = alive
            # the ego's own step is not decoded where every running rollout replays a proposal (exact:
            # `nxt` below overwrites it), nor are the vehicles that replay their forecast
            dec = reacts.clone()
            dec[0] = dec[0] & ~bool(cand.is_fixed[run].all())
            cols = dec.nonzero()[:, 0]
            idx = None if dec.all() else cols
            if not len(cols) or not run.any():
                pass  # nothing to decode (a fixed ego among replayed vehicles) or nothing running
            elif run.all():
                delta[:, cols] = _rollout_step(model, veh, vmask, ctx, cand.z, cfg, idx, frozen)
            else:
                delta[run.nonzero()[:, 0][:, None], cols] = _rollout_step(
                    model, veh[run], vmask[run], _rows(ctx, run), cand.z[run], cfg, idx, frozen)
        else:
            delta = replay_step(future[:, :, t - 1], future[:, :, t])
        if others == "constant_velocity":
            delta = torch.cat([delta[:, :1], constant_velocity_step(veh[:, 1:], step_s)], 1)
        nxt = advance(veh, delta * vmask[..., None])
        nxt[cand.is_fixed, 0, :4] = cand.fixed[cand.is_fixed, t]
        prev, veh = veh, torch.where(alive[:, None, None], nxt, veh)
        out.append(veh)
        if judge is not None:
            alive = alive & ~judge.collided(prev, veh, vmask, t)
    return torch.stack(out)


def _reactive(feats: dict, fc: Forecast, cand: Candidates, cfg: P2DBMConfig, scale_m: float) -> Any:
    """-> [A] bool, the vehicles the model moves in the rollouts (the ego always); the others
    replay their t = 0 forecast. Exact: all of them. reactive_radius_m: those within it of the
    ego at t = 0. reach_margin_m: those whose t = 0 forecast, in any of its K modes, comes
    within the margin of any candidate's ego plan at the same step of the horizon."""
    import torch

    veh = feats["veh"][0]
    A = veh.shape[0]
    reacts = torch.ones(A, dtype=torch.bool)
    if cfg.reactive_radius_m:
        reacts &= veh[:, :2].norm(dim=-1) * scale_m <= cfg.reactive_radius_m  # the ego frame: the ego is at 0
    if cfg.reach_margin_m:
        from planner_service.model.geometry import from_frame

        mean = fc.mean  # [A, K, H, 4] in each vehicle's t = 0 frame, scaled
        xy, _ = from_frame(mean[..., :2], mean[..., 2], veh[:, None, None, :2], veh[:, None, None, 2])  # the ego frame
        T = min(mean.shape[2], cand.plans.shape[1])
        ego = torch.as_tensor(cand.plans[:, :T, :2], dtype=torch.float32) / scale_m  # [C, T, 2]
        d = (xy[:, :, None, :T] - ego[None, None]).norm(dim=-1)  # [A, K, C, T]
        reacts &= d.flatten(1).min(1).values * scale_m <= cfg.reach_margin_m
    reacts[0] = True
    return reacts


def _rollout_step(model: Any, veh: Any, vmask: Any, ctx: Any, z: Any, cfg: P2DBMConfig, decode: Any = None,
                  frozen: Any = None) -> Any:
    """model.rollout_step over B rollouts (only the vehicles `decode`, all if None; only
    `frozen.queries` encoded, with `frozen`: P2DBMConfig.freeze_far), in chunks of
    cfg.rollout_chunk on cfg.rollout_threads Python threads, each torch op on one thread
    (see P2DBMConfig.rollout_chunk)."""
    import torch

    B, chunk = veh.shape[0], cfg.rollout_chunk
    more = () if frozen is None else (frozen,)  # (a model without the switch: model.naive)
    if not chunk or B <= chunk:
        return model.rollout_step(veh, vmask, ctx, z, decode, *more)
    parts = [slice(i, i + chunk) for i in range(0, B, chunk)]
    args = [(veh[p], vmask[p], _rows(ctx, p), z[p], decode, *more) for p in parts]
    if cfg.rollout_threads == 1:
        return torch.cat([model.rollout_step(*a) for a in args])
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        jobs = [_pool(cfg.rollout_threads).submit(_one_thread, model.rollout_step, *a) for a in args]
        return torch.cat([j.result() for j in jobs])
    finally:
        torch.set_num_threads(threads)


def _one_thread(fn: Any, *args: Any) -> Any:
    import torch

    torch.set_num_threads(1)  # this worker's torch ops on one thread (the setting is per thread)
    return fn(*args)


def _with_route_rows(scene: Scene, rows: np.ndarray) -> Scene:
    """A copy of the scene whose route is `rows` [n, 4] (cut to the scene's route capacity)."""
    n = min(len(rows), len(scene.route))
    route = np.zeros_like(scene.route)
    route[:n] = rows[:n]
    mask = np.zeros_like(scene.route_mask)
    mask[:n] = True
    return replace(scene, route=route, route_mask=mask)


@functools.lru_cache(maxsize=None)
def _pool(threads: int) -> ThreadPoolExecutor:
    """One pool per thread count, made at the first chunked pass (nothing at import time)."""
    return ThreadPoolExecutor(threads, thread_name_prefix="p2dbm-rollout")


def _with_route(fc: Forecast, ego: Any, feat_cfg: Any) -> Any:
    """The rollout context with the route tokens re-selected for every rolled-out ego [B, 7]."""
    import torch

    ctx = fc.rollout_ctx
    B, Q = ego.shape[0], fc.route_xy.shape[0]
    valid = ctx.valid.expand(B, -1).clone()
    valid[:, -Q:] = route_tokens(ego, fc.route_xy, feat_cfg)  # route is the last context block
    return replace(ctx, valid=valid)


def _rows(ctx: Any, keep: Any) -> Any:
    """A context whose per-rollout validity follows a subset `keep` [B] (mask or slice) of the rollouts."""
    return ctx if ctx.valid.shape[0] == 1 else replace(ctx, valid=ctx.valid[keep])


def score(start: Any, states: Any, vmask: Any, judge: Any) -> Any:
    """start [B, A, 7] the planned scene, states [T, B, A, 7] the rollouts -> discounted return
    [B] of every rollout; a collision (or leaving the road) costs rc.collision once and ends
    the rollout's reward."""
    import torch

    rc = judge.rc
    T, B = states.shape[:2]
    ret = torch.zeros(B)
    done = torch.zeros(B, dtype=torch.bool)
    for t in range(T):
        r, coll = judge.reward(start if t == 0 else states[t - 1], states[t], vmask, t)
        new = coll & ~done
        ret += (rc.discount ** t) * torch.where(done, torch.zeros_like(r), r - rc.collision * new.float())
        done |= coll
    return ret


def select(returns: Any, samples: int, worst_weight: float = 0.0) -> tuple[int, np.ndarray]:
    """-> (the best candidate, values [C]: the mean return of every candidate over its samples,
    blended with its worst sample's return by worst_weight)."""
    r = returns.view(-1, samples)
    values = r.mean(1)
    if worst_weight:
        values = (1.0 - worst_weight) * values + worst_weight * r.min(1).values
    values = values.numpy()
    return int(np.argmax(values)), values


class P2DBMPlanner(Planner):
    name = "p2dbm"

    def __init__(self, checkpoint: str | Path | None = None, name: str = "p2dbm", **overrides: Any):
        import torch

        from planner_service.planners.learned import load_model
        from planner_service.world_model import RewardConfig

        self.name = name
        # options named like a reward weight (collision, lane, speed, ...) set the reward
        reward_keys = {f.name for f in fields(RewardConfig)}
        reward_kw = {k: overrides.pop(k) for k in list(overrides) if k in reward_keys}
        self.cfg = P2DBMConfig(**overrides)
        self.reward = replace(self.cfg.reward or RewardConfig(), **reward_kw)
        self.path = checkpoint_path(checkpoint, DEFAULT_CHECKPOINT)
        loaded = load_model(self.path)  # read, hashed and built once per process, shared read-only
        self.model, self.meta, self.sha256 = loaded.model, loaded.meta, loaded.sha256
        if self.model.cfg.variant != "multimodal":
            raise ValueError(f"{self.path}: the p2dbm planner needs a multimodal checkpoint, got {self.model.cfg.variant}")
        self._torch = torch
        self._gen = torch.Generator().manual_seed(0)
        self._held: _Held | None = None
        self.last_search: SearchTrace | None = None
        self.step_s = self.model.fc.step_s

    def reset(self, run_id: str, seed: int) -> None:
        self._gen = self._torch.Generator().manual_seed(int(seed))
        self._held = None
        self.last_search = None

    def info(self) -> dict[str, Any]:
        cfg = asdict(self.cfg)
        cfg["reward"] = asdict(self.reward)
        return {"planner": self.name, "model": f"P2DBM {self.model.cfg.variant} K={self.model.cfg.modes}",
                "checkpoint": str(self.path), "checkpoint_sha256": self.sha256, "config": cfg,
                "git_commit": self.meta.get("git_commit", "")}

    def search(self, scene: Scene) -> tuple[int, np.ndarray, np.ndarray]:
        """One replan: -> (the chosen candidate, values [C] (mean discounted return per ego
        candidate), the candidates' ego trajectories [C, L, 4] (metres, ego frame: x, y, yaw,
        speed; L = max(T, the model's horizon)))."""
        from planner_service.world_model import Judge

        cfg, scale, step_s = self.cfg, self.model.fc.scale_m, self.step_s
        # replayed forecasts end at the model's horizon
        steps = cfg.plan_steps if cfg.others == "reactive" else min(cfg.plan_steps, self.model.fc.horizon)
        with self._torch.inference_mode():
            # only the ego attends to route tokens: without a learned ego mode in the rollouts
            # (proposals replay their own trajectory) re-selecting them changes nothing
            reselect = cfg.reselect_route and cfg.others == "reactive" and cfg.learned_modes
            judge = Judge.of(scene, scale, step_s, self.reward)
            passes = [(scene, cfg)]
            lane = self._lane_scene(scene) if cfg.lane_modes else None
            if lane is not None:  # the learned modes once more, with the ego's own lane as their route
                passes.append((lane, replace(cfg, proposals=False, learned_modes=True)))
            gen_state = self._gen.get_state()
            runs = []
            for i, (sc, c) in enumerate(passes):
                if i:  # the same draws of the others' modes: their modes do not read the route
                    self._gen.set_state(gen_state)
                fc = forecast(self.model, sc, reselect)  # 1.
                cand = propose(fc, sc, c, scale, step_s, self._gen)  # 2.
                states = simulate(self.model, fc, cand, steps, c.others, step_s,
                                  judge if c.prune_collided else None, c)  # 3.
                B = cand.z.shape[0]
                vmask = fc.feats["veh_mask"].expand(B, -1)
                returns = score(fc.feats["veh"].expand(B, -1, -1), states, vmask, judge)  # 4.
                values = select(returns, cand.samples, c.worst_weight)[1]
                runs.append((fc, cand, states, values))
            values = np.concatenate([r[3] for r in runs])
            plans = np.concatenate([r[1].plans for r in runs])
            best = int(np.argmax(values))  # 5.
            i, k = 0, best
            while k >= len(runs[i][3]):
                k, i = k - len(runs[i][3]), i + 1
            fc, cand, states, _ = runs[i]
            N = cand.samples
            xy = states[:, k * N:(k + 1) * N, :, :2].permute(1, 0, 2, 3) * scale  # [N, T, A, 2]
        self.last_search = SearchTrace(scene.seq, plans, values, best, xy.numpy(), fc.feats["veh_mask"][0].numpy())
        return best, values, plans

    def _lane_scene(self, scene: Scene) -> Scene | None:
        """The scene with the ego's own lane as its route (lane_modes), where the route leaves
        that lane within the plan's reach; None elsewhere."""
        v0 = scene.ego_speed_mps
        ahead = max(v0 * self.cfg.plan_steps * self.step_s, 20.0)
        rows = own_lane_route(scene.route[scene.route_mask], scene.road[scene.road_mask], ahead)
        return None if rows is None else _with_route_rows(scene, rows)

    # ---- the MPC ----
    def plan(self, scene: Scene) -> Target:
        t0 = time.perf_counter()
        held = self._held
        if held is not None and scene.seq - held.seq < self.cfg.replan_every and scene.seq > held.seq:
            return self._follow(held, scene, t0)
        k, values, traj = self.search(scene)
        plan = traj[k]  # [T, 4] metres, ego frame: x, y, yaw, speed
        x, y, yaw, speed = (float(v) for v in plan[0])
        target = Target(scene.run_id, scene.seq, x, y, yaw, max(speed, 0.0), mode=k,
                        mode_values=values.astype(np.float32), plan=plan.astype(np.float32))
        ex, ey, eyaw = (float(v) for v in scene.ego_world[:3])
        c, s = math.cos(eyaw), math.sin(eyaw)
        pts = np.concatenate([[[0.0, 0.0]], plan[:, :2]])
        wxy = np.stack([ex + c * pts[:, 0] - s * pts[:, 1], ey + s * pts[:, 0] + c * pts[:, 1]], 1)
        self._held = _Held(scene.seq, wxy, np.concatenate([[0.0], plan[:, 2]]) + eyaw,
                           np.concatenate([[scene.ego_speed_mps], plan[:, 3]]), target, values)
        target.compute_ms = (time.perf_counter() - t0) * 1e3
        return target

    def _follow(self, held: _Held, scene: Scene, t0: float) -> Target:
        """Between replans: the held plan's point 0.5 s ahead of now, in the current ego frame
        (the ego's world pose is used for this bookkeeping only; the model never sees it)."""
        el = (scene.seq - held.seq) * scene.dt_s + self.step_s
        ts = np.arange(len(held.world_xy)) * self.step_s
        wx, wy = np.interp(el, ts, held.world_xy[:, 0]), np.interp(el, ts, held.world_xy[:, 1])
        wyaw, v = np.interp(el, ts, np.unwrap(held.world_yaw)), np.interp(el, ts, held.speed)
        ex, ey, eyaw = (float(q) for q in scene.ego_world[:3])
        c, s = math.cos(eyaw), math.sin(eyaw)
        dx, dy = wx - ex, wy - ey
        yaw = (wyaw - eyaw + math.pi) % (2 * math.pi) - math.pi
        # the rest of the held plan, in the current ego frame
        px, py = held.world_xy[1:, 0] - ex, held.world_xy[1:, 1] - ey
        plan = np.stack([c * px + s * py, -s * px + c * py, held.world_yaw[1:] - eyaw, held.speed[1:]], 1)
        return Target(scene.run_id, scene.seq, c * dx + s * dy, -s * dx + c * dy, float(yaw), max(float(v), 0.0),
                      mode=held.target.mode, mode_values=held.values, plan=plan.astype(np.float32),
                      compute_ms=(time.perf_counter() - t0) * 1e3)


# The benchmark's settings (results/benchmark/): N = 4 samples per candidate and a replan every
# 0.5 s (the model's step), holding the plan in between, so that the 200-episode grid fits this
# CPU. The paper's: --planner-kw samples=8 --planner-kw replan_every=1.
BENCHMARK = {"samples": 4, "replan_every": 5}
# p2dbm_route's lane-keeping profiles where the route changes lanes (chosen on seeds >= 100:
# results/selection/route_keep 30/30, cross_to_exit seeds 100-109 8/10 against 7/10 without)
ROUTE_KEEP_LANE_MPS2 = (-7.0, -3.0, 0.0, 2.0)
# p2dbm_route passes pedestrians with 1 m to spare: at 0 m it planned to pass a crossing
# pedestrian 0.4 m away and hit them (driveway_exit seed 105; with 1 m: success)
ROUTE_PED_MARGIN_M = 1.0
# p2dbm_route values a proposal by half its mean return over the N samples and half its worst
# sample's (worst_weight, as p2dbm_rf; session 10): on the five weakest scenarios x dev seeds
# 110-139, 128/150 against 125/150 on the same episodes (results/exp/s9_route_worst5 against
# s6_base, s10_worst5_120 against s10_base_120); onramp_then_drop 28/30 against 25/30, the
# other four 100/120 against 100/120 with four lane_drop_zipper episodes changed each way.
ROUTE_WORST_WEIGHT = 0.5
# p2dbm_route's proposals as the ego drives them (route_proposals.Tracker), their speed profiles
# slowed for bends to sqrt(3 m/s^2 / curvature) (session 12), and SUMO's own collision rule in
# its rollouts: the lane-gap test (world_model.RewardConfig.lane_gap: SUMO puts the ego on the
# lane under its front bumper and counts a collision wherever the gap along that lane is
# negative, boxes apart or not; 40 of 78 dev crashes were such) with vehicle hits also tested
# at 4 poses between the 0.5 s steps. Chosen on dev seeds, paired with the registered planner:
# the five weakest scenarios x 160-179 87/100 against 78/100 (lane_drop_zipper 20/20
# against 14/20), all ten x 180-189 95/100 against 88/100 (results/exp/s12_lgstc_160,
# s12_lgstc_180 against s11_base_160, s12_base_180).
ROUTE_DRIVEN = {"track_proposals": True, "curve_lat_accel_mps2": 3.0, "lane_gap": True, "veh_substeps": 5}
# p2dbm_route's follow profiles (session 13, registered in session 14): +1.5 and +3 m/s^2 along
# the route, each kept behind the first vehicle the path runs into, 2 m plus 1 s of its speed
# behind its rear (P2DBMConfig.follow_accels_mps2, follow_headway_s): merge into a gap and stop
# behind the car ahead of it, which no constant acceleration does (the zipper's stand-offs:
# from a standstill only +1.5 / +3 moved the ego, and both ran into the crawling car ahead in
# every sample). Without the headway (0.2 s at 10 m/s) cross_to_exit rear-ended the car it
# had merged behind where that car slowed into the exit's bend. Chosen on dev seeds, paired
# with the registered planner in the same session: the five weakest scenarios x 190-239
# 230/250 against 221/250, the other five x 190-199 49/50 both (results/exp/s13_folh_190,
# s13_folh_210, s13_folh_230, s13_o5_folh_190 against s13_base_*, s13_o5_base_190), all ten
# x 240-249 93/100 against 91/100 (results/exp/s14_folh_240 against s14_base_240; 2 fixed, none
# broken). Over the five blocks 372/400 against 361/400. Costs about 1.35 x the replan.
ROUTE_FOLLOW = {"follow_accels_mps2": (1.5, 3.0), "follow_headway_s": 1.0}


@register("p2dbm")
def _p2dbm(**kw: Any) -> Planner:
    """The paper's planner: the K learned ego modes, the reactive learned others."""
    return P2DBMPlanner(**{**BENCHMARK, **kw})


@register("open_loop")
def _open_loop(**kw: Any) -> Planner:
    """The open-loop planning baseline (reference 5): same search, but every vehicle replays
    its t = 0 forecast and nobody reacts to anybody during planning."""
    return P2DBMPlanner(name="open_loop", **{**BENCHMARK, "others": "open_loop", **kw})


@register("p2dbm_route")
def _p2dbm_route(**kw: Any) -> Planner:
    """Ours, beyond the paper: route-following proposals, driven as the ego drives them, rolled
    out against the learned, reactive others (the learned ego modes are the wrong candidate
    set on this suite) and judged by SUMO's own collision rule as well (ROUTE_DRIVEN), with
    profiles that merge into a gap and stop behind the car ahead (ROUTE_FOLLOW)."""
    return P2DBMPlanner(name="p2dbm_route", **{**BENCHMARK, "proposals": True, "learned_modes": False,
                                               "keep_lane_accels_mps2": ROUTE_KEEP_LANE_MPS2,
                                               "ped_margin_m": ROUTE_PED_MARGIN_M, "worst_weight": ROUTE_WORST_WEIGHT,
                                               **ROUTE_DRIVEN, **ROUTE_FOLLOW, **kw})


ROUTEFRAME_CHECKPOINT = CHECKPOINT_DIR / "cpu_multimodal_routeframe_relax.pt"
"""The route-frame run at step 100 with the 1.5 s offset relaxation. On nine scenarios x dev seeds
110-119 it edges the same run at the end of its 10 epochs (cpu_multimodal_routeframe_e10_relax.pt),
62/90 against 59/90 (results/exp/rf_base + rf_base_o5 against rf_e10 + rf_e10_o5): the 10-epoch
file wins the merges and loses the roundabouts and the yield."""


# p2dbm_rf at the paper's N = 8 samples per candidate (the benchmark's N = 4 costs it crashes),
# made affordable by the reach approximation (issue 8: the chosen candidate the exact one's on
# 32/32 recorded searches, p2dbm_route's dev outcomes all unchanged) and exact chunked passes.
# Chosen on dev seeds 110-119, all ten scenarios: 82/100 against N = 4's 69/100
# (results/exp/s6_rf_n8r10, s6_rf_base). The speed term reads the limit of the lane the
# rolled-out ego is on (RewardConfig.limit_from_road; session 7): 86/100 against 82/100 on the
# same episodes (results/exp/s7_rf_limit), onramp_then_drop 8/10 against 2/10 (its ego left an
# 80 km/h ramp for a 40 km/h zone at 18 m/s: every rollout was paid for the ramp's limit).
# Where the route leaves the ego's lane, the learned modes also along the own lane (lane_modes;
# session 8): the route-frame modes follow the route, so from a standstill every one of them
# cut across two lanes of traffic in cross_to_exit. On the same dev episodes: 33/40 against
# 31/40 on the four lane-change scenarios (results/exp/s8_rf_lanemodes3), cross_to_exit 8/10
# against 6/10; on the other six the switch (as in s8_rf_lanemodes2, whose own-lane test was
# looser) changed no outcome: 88/100 against 86/100 over all ten.
# A candidate's value is half its mean return over the N samples, half its worst sample's
# (worst_weight; session 9): on the four lane-change scenarios x dev seeds 110-129, 67/80
# against 62/80 on the same episodes (results/exp/s9_rf_worst5, s9_rf_worst5_120);
# onramp_then_drop 19/20 against 12/20 (accelerating towards the drop beside a slow car won
# on the mean of draws in which that car moved on); on the other six, tested after the test
# grid: 55/60 against 55/60 (results/exp/s9_rf_worst5_o6).
ROUTEFRAME_SETTINGS = {"samples": 8, "reach_margin_m": 10.0, "rollout_chunk": 16, "limit_from_road": True,
                       "lane_modes": True, "worst_weight": 0.5}


@register("p2dbm_rf")
def _p2dbm_rf(**kw: Any) -> Planner:
    """The paper's planner (the K learned ego modes, the reactive learned others) on the
    route-frame checkpoint: its ego modes are expressed along the route (ModelConfig
    ego_route_frame), so they follow it; see the README's route-aware model section. N = 8
    (the paper's), replan every 0.5 s, vehicles out of the ego's reach replay their forecast;
    where the route leaves the ego's lane, the modes also along the own lane (lane_modes, ours);
    a candidate's value blends its mean return with its worst sample's (worst_weight, ours)."""
    return P2DBMPlanner(**{"checkpoint": ROUTEFRAME_CHECKPOINT, "name": "p2dbm_rf", **BENCHMARK,
                           **ROUTEFRAME_SETTINGS, **kw})
