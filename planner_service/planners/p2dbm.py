"""The P2DBM closed-loop planner (paper IV; reference 4): MPC over discrete ego behaviour modes.

Every replan, as a visible pipeline:
  1. forecast: one pass of the model on the scene -> K modes per vehicle and P(z | x0),
  2. propose: for each of the K ego modes, N samples of the other vehicles' modes drawn from
     P(z | x0) and held fixed (common random numbers across ego modes, so the comparison
     between ego modes is not blurred by different draws: reference 8.11),
  3. simulate: all K*N rollouts advance together, T steps of 0.5 s; every step is one batched
     forward pass whose first predicted step of each vehicle's mode is written back,
  4. score: discounted reward (collision, lane, speed; leaving the road counts as a collision,
     our addition) on every new state,
  5. select: the ego mode with the best mean return; its first waypoint is the Target.
The t = 0 pass is shared by all rollouts and the static context is projected once per replan
(DESIGN "Where the cost is"). torch is imported only when a planner is built.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner_service.planners import register
from planner_service.planners.base import Planner
from planner_service.planners.learned import CHECKPOINT_DIR
from planner_service.wire import Scene, Target

DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "cpu_multimodal.pt"


@dataclass(frozen=True)
class P2DBMConfig:
    samples: int = 8  # N samples per ego mode (reference 4.1)
    plan_steps: int = 8  # T steps of 0.5 s (reference plan_T = 4 s)
    replan_every: int = 1  # ticks between replans (1 = every 0.1 s, as the reference)
    closed_loop: bool = True  # False: the open-loop baseline (one forward pass, fixed futures)
    threads: int = 0  # torch threads (0 = leave torch's default)
    reward: Any = None  # RewardConfig; None = the paper's merge weights

    def __post_init__(self) -> None:
        if self.samples < 1 or self.plan_steps < 1 or self.replan_every < 1:
            raise ValueError("samples, plan_steps and replan_every must be >= 1")


@dataclass
class _Held:
    seq: int
    world_xy: np.ndarray  # [H+1, 2] the plan in the world frame, from the ego at planning time
    world_yaw: np.ndarray
    speed: np.ndarray
    target: Target
    values: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))


class P2DBMPlanner(Planner):
    name = "p2dbm"

    def __init__(self, checkpoint: str | Path | None = None, name: str = "p2dbm", **overrides: Any):
        import torch

        from planner_service.model import checkpoint as ckpt
        from planner_service.world_model import RewardConfig

        self.name = name
        self.cfg = P2DBMConfig(**overrides)
        self.reward = self.cfg.reward or RewardConfig()
        self.path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        self.model, self.meta = ckpt.load(self.path)
        if self.model.cfg.variant != "multimodal":
            raise ValueError(f"{self.path}: the p2dbm planner needs a multimodal checkpoint, got {self.model.cfg.variant}")
        self.sha256 = ckpt.file_sha256(self.path)
        if self.cfg.threads:
            torch.set_num_threads(self.cfg.threads)
        self._torch = torch
        self._gen = torch.Generator().manual_seed(0)
        self._held: _Held | None = None
        self.step_s = self.model.fc.step_s

    def reset(self, run_id: str, seed: int) -> None:
        self._gen = self._torch.Generator().manual_seed(int(seed))
        self._held = None

    def info(self) -> dict[str, Any]:
        cfg = asdict(self.cfg)
        cfg["reward"] = asdict(self.reward)
        return {"planner": self.name, "model": f"P2DBM {self.model.cfg.variant} K={self.model.cfg.modes}",
                "checkpoint": str(self.path), "checkpoint_sha256": self.sha256, "config": cfg,
                "git_commit": self.meta.get("git_commit", "")}

    # ---- the MPC ----
    def plan(self, scene: Scene) -> Target:
        t0 = time.perf_counter()
        held = self._held
        if held is not None and scene.seq - held.seq < self.cfg.replan_every and scene.seq > held.seq:
            return self._follow(held, scene, t0)
        values, traj = self._search(scene)
        k = int(np.argmax(values))
        plan = traj[k]  # [H, 4] metres, ego frame: x, y, yaw, speed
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

    def _search(self, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
        """-> values [K] (mean discounted return per ego mode), ego trajectories [K, H, 4] (m)."""
        torch = self._torch
        from planner_service.model.features import featurize, to_tensors
        from planner_service.world_model import advance, step_reward

        fc, rc = self.model.fc, self.reward
        scale = fc.scale_m
        with torch.no_grad():
            f = to_tensors(featurize([scene], fc))
            ctx = self.model.encode_context(f)  # 3. road, lights, stops, route: projected once
            pred0 = self.model(f, context=ctx)  # 1. forecast: the shared t = 0 pass
            A, K = pred0.logits.shape[1:]
            N = self.cfg.samples
            B = K * N
            # 2. propose: others' modes ~ P(z | x0), one draw per sample index shared by every ego mode
            probs = pred0.logits[0].softmax(-1)  # [A, K]
            draws = torch.multinomial(probs, N, replacement=True, generator=self._gen).T  # [N, A]
            z = draws.repeat(K, 1)  # [B, A]
            z[:, 0] = torch.arange(K).repeat_interleave(N)
            vmask = f["veh_mask"].expand(B, -1)
            veh = f["veh"].expand(B, -1, -1).clone()
            route = scene.route[scene.route_mask, :2].astype(np.float32)
            route_xy = torch.as_tensor(route)
            road = torch.as_tensor(scene.road[scene.road_mask][:, :4].astype(np.float32))
            peds = self._pedestrians(scene)
            ret = torch.zeros(B)
            done = torch.zeros(B, dtype=torch.bool)
            bi, ai = torch.arange(B)[:, None], torch.arange(A)[None]
            first = pred0.mean[0, :, :, 0]  # [A, K, 4]
            delta = first[ai.expand(B, A), z]  # [B, A, 4]
            fixed = pred0.mean[0][ai.expand(B, A), z]  # [B, A, H, 4] open-loop futures
            steps = self.cfg.plan_steps if self.cfg.closed_loop else min(self.cfg.plan_steps, fc.horizon)
            for t in range(steps):
                if self.cfg.closed_loop and t > 0:  # 3. simulate: one batched pass, first step written back
                    batch = dict(f, veh=veh, veh_mask=vmask)
                    pred = self.model(batch, context=ctx)
                    delta = pred.mean[bi, ai, z, 0]
                elif not self.cfg.closed_loop and t > 0:
                    delta = _relative_step(fixed[:, :, t - 1], fixed[:, :, t])
                delta = delta * vmask[..., None]
                veh = advance(veh, delta)
                r, coll, _ = step_reward(veh, vmask, route_xy, scale, rc, road)  # 4. score
                if peds is not None:
                    coll = coll | self._hits_pedestrian(veh, peds, (t + 1) * self.step_s, scale)
                new = coll & ~done
                ret += (rc.discount ** t) * torch.where(done, torch.zeros_like(r), r - rc.collision * new.float())
                done |= coll
            values = ret.view(K, N).mean(1).numpy()
            ego = pred0.mean[0, 0].double().numpy()  # [K, H, 4] in the ego frame, scaled
        v0 = scene.ego_speed_mps
        traj = np.stack([ego[..., 0] * scale, ego[..., 1] * scale, ego[..., 2], v0 + ego[..., 3] * scale], -1)
        return values, traj

    def _pedestrians(self, scene: Scene):
        p = scene.pedestrians[scene.pedestrians_mask]
        return None if len(p) == 0 else self._torch.as_tensor(p.astype(np.float32))

    def _hits_pedestrian(self, veh, peds, t_s: float, scale: float):
        """Pedestrians at constant velocity (reference 4.3) against the ego box."""
        torch = self._torch
        from planner_service.world_model import boxes_overlap

        px = peds[:, 0] + peds[:, 3] * torch.cos(peds[:, 2]) * t_s
        py = peds[:, 1] + peds[:, 3] * torch.sin(peds[:, 2]) * t_s
        pb = torch.stack([px, py, peds[:, 2], peds[:, 4], peds[:, 5]], -1)  # [P, 5]
        e = veh[:, 0]
        eb = torch.stack([e[:, 0] * scale, e[:, 1] * scale, e[:, 2], e[:, 4] * scale, e[:, 5] * scale], -1)
        return boxes_overlap(eb[:, None], pb[None]).any(-1)


def _relative_step(prev, nxt):
    """Open-loop baseline: the step from pose prev to pose nxt (both [..., 4] in the vehicle's
    t0 frame) expressed in prev's frame, so `advance` replays the fixed future exactly."""
    import torch

    c, s = torch.cos(prev[..., 2]), torch.sin(prev[..., 2])
    dx, dy = nxt[..., 0] - prev[..., 0], nxt[..., 1] - prev[..., 1]
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, nxt[..., 2] - prev[..., 2], nxt[..., 3] - prev[..., 3]], -1)


@register("p2dbm")
def _p2dbm(**kw: Any) -> Planner:
    return P2DBMPlanner(**kw)


@register("open_loop")
def _open_loop(**kw: Any) -> Planner:
    """The open-loop planning baseline (reference 5): same search, but every vehicle replays
    its t = 0 forecast and nobody reacts to anybody during planning."""
    return P2DBMPlanner(name="open_loop", closed_loop=False, **kw)
