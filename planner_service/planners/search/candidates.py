"""Step 2 of the search: the ego candidates and the others' modes.

Candidates come from sources, one per family, each a function of the planned scene and its
forecast (and the config that switches it on) to plans in metres, ego frame:
  learned_modes    the model's K ego modes (the paper), which the rollouts decode;
  route_profiles   route-following speed profiles x lateral offsets (ours; route_proposals);
  follow_profiles  profiles that stay behind the first car on the path (ours);
  lane_keeping     where the route leaves the ego's lane ahead, profiles in that lane (ours).
A proposal's rollouts replay its trajectory. The others' modes are drawn from P(z | x0) once
per sample and shared by every ego candidate (common random numbers: the comparison between
candidates is not blurred by different draws; reference 8.11).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np
import torch

from planner_service.planners.route_proposals import leaves_lane, route_proposals, trace_lane
from planner_service.planners.search.config import P2DBMConfig
from planner_service.planners.search.forecast import Forecast
from planner_service.wire import Scene


@dataclass
class Candidates:
    """C ego candidates x N samples = B rollouts, candidate-major (b = c * N + n).
    z [B, A]: every vehicle's mode (the ego's: its learned mode, or 0 for a proposal);
    fixed [B, T, 4] (scaled ego frame) the proposal each rollout's ego replays, with
    is_fixed [B]; plans [C, L, 4] every candidate's ego trajectory in metres (x, y, yaw, speed)."""

    z: Any
    fixed: Any
    is_fixed: Any
    plans: np.ndarray
    samples: int


@dataclass
class Proposed:
    """One source's candidates: plans [c, L, 4] (metres, ego frame); ego_modes [c], the learned
    mode each one decodes, or None for proposals, whose rollouts replay the plan."""

    plans: np.ndarray
    ego_modes: list[int] | None = None


def _ego(scene: Scene) -> tuple[float, float, np.ndarray]:
    """The ego's speed (m/s), its lane's speed limit (m/s) and the route [Q, 2] (metres)."""
    return scene.ego_speed_mps, float(scene.vehicles[0, 6]), scene.route[scene.route_mask, :2]


def _others(scene: Scene) -> tuple[np.ndarray, tuple[float, float]]:
    """The scene's other vehicles [M, 6] (x, y, yaw, speed, length, width; ego frame, metres)
    and the ego's (length, width), for the follow profiles."""
    m = scene.vehicles_mask.copy()
    m[0] = False
    return scene.vehicles[m, :6].astype(np.float64), (float(scene.vehicles[0, 4]), float(scene.vehicles[0, 5]))


def _steps(fc: Forecast, cfg: P2DBMConfig) -> int:
    """L = max(T, H): the length of the proposals' plans (the rollout uses the first T steps)."""
    return max(cfg.plan_steps, fc.mean.shape[2])


def learned_modes(scene: Scene, fc: Forecast, cfg: P2DBMConfig, scale: float, step_s: float) -> Proposed | None:
    if not cfg.learned_modes:
        return None
    ego = fc.mean[0].double().numpy()  # [K, H, 4] the ego's modes, scaled
    plans = np.stack([ego[..., 0] * scale, ego[..., 1] * scale, ego[..., 2], scene.ego_speed_mps + ego[..., 3] * scale], -1)
    return Proposed(plans, list(range(len(plans))))


def route_profiles(scene: Scene, fc: Forecast, cfg: P2DBMConfig, scale: float, step_s: float) -> Proposed | None:
    if not cfg.proposals:
        return None
    v0, limit, route = _ego(scene)
    return Proposed(route_proposals(route, v0, limit, _steps(fc, cfg), step_s, cfg.profiles.proposal_config))


def follow_profiles(scene: Scene, fc: Forecast, cfg: P2DBMConfig, scale: float, step_s: float) -> Proposed | None:
    """Merge into a gap, stop behind the car ahead (ProposalProfiles.follow_accels_mps2)."""
    p = cfg.profiles
    if not (cfg.proposals and p.follow_accels_mps2):
        return None
    v0, limit, route = _ego(scene)
    others, size = _others(scene)
    follow = replace(p.proposal_config, accels_mps2=p.follow_accels_mps2, **p.follow_settings)
    return Proposed(route_proposals(route, v0, limit, _steps(fc, cfg), step_s, follow, others, size))


def lane_keeping(scene: Scene, fc: Forecast, cfg: P2DBMConfig, scale: float, step_s: float) -> Proposed | None:
    """Where the route changes lanes ahead: also hold the current lane (keep_lane_accels_mps2)."""
    p = cfg.profiles
    if not (cfg.proposals and p.keep_lane_accels_mps2):
        return None
    v0, limit, route = _ego(scene)
    lane, _ = trace_lane(scene.road[scene.road_mask])
    if not leaves_lane(route, lane, max(v0 * cfg.plan_steps * step_s, 20.0)):
        return None
    keep = replace(p.proposal_config, accels_mps2=p.keep_lane_accels_mps2, lateral_offsets_m=(0.0,))
    return Proposed(route_proposals(lane, v0, limit, _steps(fc, cfg), step_s, keep))


Source = Callable[[Scene, Forecast, P2DBMConfig, float, float], "Proposed | None"]
SOURCES: tuple[Source, ...] = (learned_modes, route_profiles, follow_profiles, lane_keeping)
"""In this order: the learned modes come first, the proposals last."""


def _hold_to(plans: np.ndarray, length: int) -> np.ndarray:
    """plans [c, l, 4] held at their last pose to `length` steps (learned plans end at the model's horizon)."""
    if plans.shape[1] >= length:
        return plans
    return np.concatenate([plans, np.repeat(plans[:, -1:], length - plans.shape[1], 1)], 1)


def propose(fc: Forecast, scene: Scene, cfg: P2DBMConfig, scale: float, step_s: float, gen: Any,
            sources: tuple[Source, ...] = SOURCES, extra: Proposed | None = None,
            carry: Callable[[Any], Any] | None = None) -> Candidates:
    """extra: one more proposal, after every source's (warm_plan: the previous replan's plan);
    carry(draws [N, A]) -> draws: the others' modes carried over from the previous replan."""
    N, T = cfg.samples, cfg.plan_steps
    draws = torch.multinomial(fc.probs, N, replacement=True, generator=gen).T  # [N, A] others' modes
    if carry is not None:
        draws = carry(draws)
    found = [p for p in (source(scene, fc, cfg, scale, step_s) for source in sources) if p is not None]
    if extra is not None:
        found.append(extra)
    learned = [p for p in found if p.ego_modes is not None]
    props = [p.plans for p in found if p.ego_modes is None]
    length = max(p.plans.shape[1] for p in found)
    plans = [_hold_to(p.plans, length) for p in learned] + ([np.concatenate(props)] if props else [])
    n_prop = len(plans[-1]) if props else 0
    ego_modes = [k for p in learned for k in p.ego_modes] + [0] * n_prop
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
