"""Step 3 of the search: all C*N rollouts advance together, T steps of 0.5 s (scaled ego frame
of the planned scene, see planner_service.world_model). How the others move is one named step
(config.OTHERS): `reactive` (one batched model pass whose first predicted step of each
vehicle's mode is written back, the t = 0 pass shared), `open_loop` (the t = 0 forecast
replayed) or `constant_velocity`. A learned ego mode moves like the others, a proposal replays
its trajectory. The rollout switches (config.RolloutSwitches) make it faster: exactly
(chunks on threads, pruning collided rollouts) or approximately (vehicles out of reach replay
their forecast, and with freeze_far keep their t = 0 keys and values)."""
from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import torch

from planner_service.model.geometry import from_frame
from planner_service.planners.search.candidates import Candidates
from planner_service.planners.search.config import RolloutSwitches
from planner_service.planners.search.forecast import Forecast, rows, with_route
from planner_service.world_model import advance, constant_velocity_step, replay_step


def simulate(model: Any, fc: Forecast, cand: Candidates, steps: int, others: str, step_s: float,
             judge: Any = None, cfg: RolloutSwitches = RolloutSwitches(), halve: Any = None) -> Any:
    """-> states [T, B, A, 7]: the rolled-out scene after every step (scaled ego frame).
    With a `judge`, a rollout that has collided leaves the model's batch (exact: nothing after
    its collision counts); its later states repeat its last one. With `halve` (successive
    halving, cfg.halve_after steps): halve(states so far [t, B, A, 7]) -> [B] bool, the
    rollouts that go on; the others leave the batch as collided ones do."""
    f = fc.feats
    B, A = cand.z.shape
    vmask = f["veh_mask"].expand(B, -1)
    veh = f["veh"].expand(B, -1, -1).clone()
    ai = torch.arange(A)[None].expand(B, A)
    future = fc.mean[ai, cand.z]  # [B, A, H, 4] every vehicle's t = 0 forecast of its mode
    alive = torch.ones(B, dtype=torch.bool)
    reacts = reactive(f, fc, cand, cfg, model.fc.scale_m)  # [A] bool: these vehicles are decoded
    frozen = None
    if cfg.freeze_far and others == "reactive" and bool((~reacts).any()):  # ... and only these are encoded
        frozen = model.frozen_states(f, fc.ctx, reacts.nonzero()[:, 0])
    out = []
    for t in range(steps):
        if t == 0:
            delta = future[:, :, 0]  # the shared t = 0 pass
        elif others == "reactive":
            delta = _reactive_step(model, fc, cand, veh, vmask, future, alive, reacts, frozen, t, step_s, cfg)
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
        if halve is not None and t + 1 == cfg.halve_after and t + 1 < steps:
            alive = alive & halve(torch.stack(out))
    return torch.stack(out)


def _reactive_step(model: Any, fc: Forecast, cand: Candidates, veh: Any, vmask: Any, future: Any, run: Any,
                   reacts: Any, frozen: Any, t: int, step_s: float, cfg: RolloutSwitches) -> Any:
    """-> delta [B, A, 4] of step t > 0 = model(rolled-out scene).mean[b, a, z[b, a], 0], only
    what is read: for the running rollouts `run` [B] and the vehicles that react [A]; the
    others replay their forecast (constant velocity past its horizon)."""
    B, A = cand.z.shape
    far = ~reacts
    delta = torch.zeros(B, A, 4)
    if far.any():  # the vehicles out of reach replay their forecast (reactive_radius_m, reach_margin_m)
        delta[:, far] = (replay_step(future[:, far, t - 1], future[:, far, t]) if t < future.shape[2]
                         else constant_velocity_step(veh[:, far], step_s))
    ctx = fc.ctx if fc.rollout_ctx is None else with_route(fc, veh[:, 0], model.fc)
    # the ego's own step is not decoded where every running rollout replays a proposal (exact:
    # simulate overwrites it), nor are the vehicles that replay their forecast
    dec = reacts.clone()
    dec[0] = dec[0] & ~bool(cand.is_fixed[run].all())
    cols = dec.nonzero()[:, 0]
    idx = None if dec.all() else cols
    if not len(cols) or not run.any():
        pass  # nothing to decode (a fixed ego among replayed vehicles) or nothing running
    elif run.all():
        delta[:, cols] = rollout_step(model, veh, vmask, ctx, cand.z, cfg, idx, frozen)
    else:
        delta[run.nonzero()[:, 0][:, None], cols] = rollout_step(
            model, veh[run], vmask[run], rows(ctx, run), cand.z[run], cfg, idx, frozen)
    return delta


def reactive(feats: dict, fc: Forecast, cand: Candidates, cfg: RolloutSwitches, scale_m: float) -> Any:
    """-> [A] bool, the vehicles the model moves in the rollouts (the ego always); the others
    replay their t = 0 forecast. Exact: all of them. reactive_radius_m: those within it of the
    ego at t = 0. reach_margin_m: those whose t = 0 forecast, in any of its K modes, comes
    within the margin of any candidate's ego plan at the same step of the horizon."""
    veh = feats["veh"][0]
    A = veh.shape[0]
    reacts = torch.ones(A, dtype=torch.bool)
    if cfg.reactive_radius_m:
        reacts &= veh[:, :2].norm(dim=-1) * scale_m <= cfg.reactive_radius_m  # the ego frame: the ego is at 0
    if cfg.reach_margin_m:
        mean = fc.mean  # [A, K, H, 4] in each vehicle's t = 0 frame, scaled
        xy, _ = from_frame(mean[..., :2], mean[..., 2], veh[:, None, None, :2], veh[:, None, None, 2])  # the ego frame
        T = min(mean.shape[2], cand.plans.shape[1])
        ego = torch.as_tensor(cand.plans[:, :T, :2], dtype=torch.float32) / scale_m  # [C, T, 2]
        d = (xy[:, :, None, :T] - ego[None, None]).norm(dim=-1)  # [A, K, C, T]
        reacts &= d.flatten(1).min(1).values * scale_m <= cfg.reach_margin_m
    reacts[0] = True
    return reacts


def rollout_step(model: Any, veh: Any, vmask: Any, ctx: Any, z: Any, cfg: RolloutSwitches, decode: Any = None,
                 frozen: Any = None) -> Any:
    """model.rollout_step over B rollouts (only the vehicles `decode`, all if None; only
    `frozen.queries` encoded, with `frozen`: freeze_far), in chunks of cfg.rollout_chunk on
    cfg.rollout_threads Python threads, each torch op on one thread (see RolloutSwitches)."""
    B, chunk = veh.shape[0], cfg.rollout_chunk
    more = () if frozen is None else (frozen,)  # (a model without the switch: model.naive)
    if not chunk or B <= chunk:
        return model.rollout_step(veh, vmask, ctx, z, decode, *more)
    parts = [slice(i, i + chunk) for i in range(0, B, chunk)]
    args = [(veh[p], vmask[p], rows(ctx, p), z[p], decode, *more) for p in parts]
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
    torch.set_num_threads(1)  # this worker's torch ops on one thread (the setting is per thread)
    return fn(*args)


@functools.lru_cache(maxsize=None)
def _pool(threads: int) -> ThreadPoolExecutor:
    """One pool per thread count, made at the first chunked pass (nothing at import time)."""
    return ThreadPoolExecutor(threads, thread_name_prefix="p2dbm-rollout")
