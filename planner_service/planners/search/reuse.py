"""Reuse across replans and fewer candidates after the first steps (RolloutSwitches: warm_plan,
warm_modes, halve_after; all off in the registered planners).

  Warm      what a replan leaves for the next one: its chosen plan, the ego's world pose, and
            the others' sampled modes by vehicle id;
  shifted   the previous plan shifted by the time since it, in the current ego frame, as one
            more candidate (a proposal, replayed);
  carry     the previous replan's sampled modes for the vehicles seen then;
  Halving   successive halving: after `halve_after` steps, candidates whose partial value is far
            below the best one's leave the rollouts' batch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from planner_service.planners.search.candidates import Proposed
from planner_service.planners.search.config import RolloutSwitches
from planner_service.planners.search.scoring import score
from planner_service.planners.search.selection import select
from planner_service.wire import Scene


@dataclass
class Warm:
    """seq and ego_world [4] (world x, y, yaw, speed) of the replan; plan [L, 4] its chosen
    plan (metres, its ego frame: x, y, yaw, speed at step_s, 2 step_s, ...); ids [A] the
    model's vehicle rows' ids (-1 = padding) and draws [N, A] their sampled modes."""

    seq: int
    ego_world: np.ndarray
    plan: np.ndarray
    ids: np.ndarray
    draws: np.ndarray


def shifted(warm: Warm, scene: Scene, length: int, step_s: float) -> Proposed | None:
    """The previous plan at step_s, 2 step_s, ... from now, in the current ego frame (past its
    end: on along its last heading at its last speed) -> one proposal [1, length, 4]; None
    where the previous replan is not older than this scene or older than its plan."""
    el = (scene.seq - warm.seq) * scene.dt_s
    if el <= 0 or el >= len(warm.plan) * step_s:
        return None
    ex, ey, eyaw = (float(v) for v in warm.ego_world[:3])
    c, s = math.cos(eyaw), math.sin(eyaw)
    p = np.concatenate([[[0.0, 0.0, 0.0, float(warm.ego_world[3])]], warm.plan.astype(np.float64)])  # [L+1, 4]
    wx, wy = ex + c * p[:, 0] - s * p[:, 1], ey + s * p[:, 0] + c * p[:, 1]
    wyaw = np.unwrap(p[:, 2] + eyaw)
    ts = np.arange(len(p)) * step_s
    tq = el + np.arange(1, length + 1) * step_s
    past = np.maximum(tq - ts[-1], 0.0)
    qx = np.interp(tq, ts, wx) + past * p[-1, 3] * math.cos(wyaw[-1])
    qy = np.interp(tq, ts, wy) + past * p[-1, 3] * math.sin(wyaw[-1])
    qyaw, qv = np.interp(tq, ts, wyaw), np.interp(tq, ts, p[:, 3])
    nx, ny, nyaw = (float(v) for v in scene.ego_world[:3])
    cn, sn = math.cos(nyaw), math.sin(nyaw)
    dx, dy = qx - nx, qy - ny
    yaw = (qyaw - nyaw + math.pi) % (2 * math.pi) - math.pi
    return Proposed(np.stack([cn * dx + sn * dy, -sn * dx + cn * dy, yaw, qv], -1)[None])


def carry(warm: Warm, ids: np.ndarray):
    """-> draws [N, A] -> draws: the vehicles (not the ego) seen at the previous replan keep
    the modes sampled for them then; the others keep the new draws."""
    prev = {int(i): a for a, i in enumerate(warm.ids) if a > 0 and i >= 0}
    pairs = [(a, prev[int(i)]) for a, i in enumerate(ids) if a > 0 and int(i) in prev]

    def apply(draws: Any) -> Any:
        if not pairs or warm.draws.shape[0] != draws.shape[0]:
            return draws
        now, then = (torch.as_tensor(x) for x in zip(*pairs))
        out = draws.clone()
        out[:, now] = torch.as_tensor(warm.draws)[:, then].to(out.dtype)
        return out

    return apply


class Halving:
    """The `halve` of rollout.simulate: after cfg.halve_after steps, the candidates whose
    partial value is more than cfg.halve_margin below the best one's (and all but the best
    cfg.halve_keep) stop. start [B, A, 7], vmask [B, A]: the planned scene; samples N."""

    def __init__(self, start: Any, vmask: Any, judge: Any, samples: int, worst_weight: float, cfg: RolloutSwitches):
        self.start, self.vmask, self.judge = start, vmask, judge
        self.samples, self.worst_weight, self.cfg = samples, worst_weight, cfg
        self.kept: np.ndarray | None = None  # [C] bool, once cut
        self.partial: np.ndarray | None = None  # [C] the values at the cut

    def __call__(self, states: Any) -> Any:
        _, v = select(score(self.start, states, self.vmask, self.judge), self.samples, self.worst_weight)
        keep = v >= v.max() - self.cfg.halve_margin
        if self.cfg.halve_keep and keep.sum() > self.cfg.halve_keep:
            keep = np.zeros_like(keep)
            keep[np.argsort(-v, kind="stable")[:self.cfg.halve_keep]] = True
        self.kept, self.partial = keep, v
        return torch.as_tensor(keep).repeat_interleave(self.samples)

    def values(self, final: np.ndarray) -> np.ndarray:
        """final [C] -> the values: a dropped candidate's is its partial value, capped
        halve_margin below the lowest kept one's final value (it is never chosen)."""
        if self.kept is None or self.kept.all():
            return final
        out = final.copy()
        drop = ~self.kept
        out[drop] = np.minimum(self.partial[drop], final[self.kept].min() - max(self.cfg.halve_margin, 1e-3))
        return out
