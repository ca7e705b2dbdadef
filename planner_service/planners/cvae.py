"""The continuous-latent baseline (paper V, Table I "CVAE"; reference 5): the closed-loop
search of `p2dbm`, but behaviours are Gaussian latents of the cvae model instead of discrete modes.

Every replan, as a visible pipeline:
  1. propose: K ego latents and N latents per other vehicle, all drawn from the prior
     N(0, I); rollout (k, n) pairs ego latent k with the others' draw n, so every ego
     candidate faces the same N futures (common random numbers, as p2dbm),
  2. simulate: the K*N rollouts advance together, T steps of 0.5 s, each step one batched
     forward pass with every vehicle's latent held fixed; each vehicle's first predicted step
     is written back (the world model of planner_service.world_model),
  3. score: the p2dbm reward (collision, lane, speed; off the road counts as a collision;
     pedestrians at constant velocity),
  4. select: the ego latent with the best mean return; its forecast's first waypoint (0.5 s
     ahead) is the Target.
The budget equals p2dbm's: K ego candidates x N samples (the paper: 8 x 8 = 64; registered
with p2dbm's benchmark settings, N = 4 and a replan every 0.5 s). torch is imported only
when a planner is built.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner_service.planners import register
from planner_service.planners.base import Planner
from planner_service.planners.learned import CHECKPOINT_DIR
from planner_service.planners.p2dbm import BENCHMARK, SearchTrace
from planner_service.wire import Scene, Target

DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "cpu_cvae.pt"


@dataclass(frozen=True)
class CVAEConfig:
    ego_latents: int = 8  # K ego candidates (p2dbm: K = 8 modes)
    samples: int = 8  # N draws of the others' latents (p2dbm: N samples per ego mode)
    plan_steps: int = 8  # T steps of 0.5 s
    replan_every: int = 1  # ticks between replans
    threads: int = 0  # torch threads (0 = torch's default)

    def __post_init__(self) -> None:
        if min(self.ego_latents, self.samples, self.plan_steps, self.replan_every) < 1:
            raise ValueError("ego_latents, samples, plan_steps and replan_every must be >= 1")


class CVAEPlanner(Planner):
    name = "cvae"

    def __init__(self, checkpoint: str | Path | None = None, name: str = "cvae", **overrides: Any):
        import torch

        from planner_service.model import checkpoint as ckpt
        from planner_service.world_model import RewardConfig

        self.name = name
        self.cfg = CVAEConfig(**overrides)
        self.reward = RewardConfig()
        self.path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        self.model, self.meta = ckpt.load(self.path)
        if self.model.cfg.variant != "cvae":
            raise ValueError(f"{self.path}: the cvae planner needs a cvae checkpoint, got {self.model.cfg.variant}")
        self.sha256 = ckpt.file_sha256(self.path)
        if self.cfg.threads:
            torch.set_num_threads(self.cfg.threads)
        self._torch = torch
        self._gen = torch.Generator().manual_seed(0)
        self._held: tuple[int, np.ndarray, np.ndarray, np.ndarray, Target] | None = None
        self.last_search: SearchTrace | None = None  # the last replan, for pictures
        self.step_s = self.model.fc.step_s

    def reset(self, run_id: str, seed: int) -> None:
        self._gen = self._torch.Generator().manual_seed(int(seed))
        self._held = None

    def info(self) -> dict[str, Any]:
        cfg = asdict(self.cfg)
        cfg["reward"] = asdict(self.reward)
        return {"planner": self.name, "model": f"P2DBM cvae latent={self.model.cfg.latent}",
                "checkpoint": str(self.path), "checkpoint_sha256": self.sha256, "config": cfg,
                "git_commit": self.meta.get("git_commit", "")}

    def plan(self, scene: Scene) -> Target:
        t0 = time.perf_counter()
        if self._held is not None and 0 < scene.seq - self._held[0] < self.cfg.replan_every:
            return self._follow(scene, t0)
        values, traj, rollouts, mask = self._search(scene)
        k = int(np.argmax(values))
        plan = traj[k]  # [H, 4] ego frame: x_m, y_m, yaw_rad, speed_mps
        x, y, yaw, speed = (float(v) for v in plan[0])
        target = Target(scene.run_id, scene.seq, x, y, yaw, max(speed, 0.0), mode=k,
                        mode_values=values.astype(np.float32), plan=plan.astype(np.float32))
        # for pictures, in process only (not on the wire): every ego candidate, the chosen one's rollouts
        self.last_search = SearchTrace(scene.seq, traj.astype(np.float32), values.astype(np.float32), k,
                                       rollouts[k].transpose(0, 2, 1, 3), mask)
        ex, ey, eyaw = (float(v) for v in scene.ego_world[:3])
        c, s = math.cos(eyaw), math.sin(eyaw)
        pts = np.concatenate([[[0.0, 0.0]], plan[:, :2]])
        wxy = np.stack([ex + c * pts[:, 0] - s * pts[:, 1], ey + s * pts[:, 0] + c * pts[:, 1]], 1)
        wyaw = np.concatenate([[0.0], plan[:, 2]]) + eyaw
        self._held = (scene.seq, wxy, wyaw, np.concatenate([[scene.ego_speed_mps], plan[:, 3]]), target)
        target.compute_ms = (time.perf_counter() - t0) * 1e3
        return target

    def _follow(self, scene: Scene, t0: float) -> Target:
        """Between replans: the held plan's point 0.5 s ahead of now, in the current ego frame."""
        seq0, wxy, wyaw, wspeed, held = self._held
        el = (scene.seq - seq0) * scene.dt_s + self.step_s
        ts = np.arange(len(wxy)) * self.step_s
        ex, ey, eyaw = (float(q) for q in scene.ego_world[:3])
        c, s = math.cos(eyaw), math.sin(eyaw)
        dx, dy = np.interp(el, ts, wxy[:, 0]) - ex, np.interp(el, ts, wxy[:, 1]) - ey
        yaw = (np.interp(el, ts, np.unwrap(wyaw)) - eyaw + math.pi) % (2 * math.pi) - math.pi
        px, py = wxy[1:, 0] - ex, wxy[1:, 1] - ey
        plan = np.stack([c * px + s * py, -s * px + c * py, wyaw[1:] - eyaw, wspeed[1:]], 1)
        return Target(scene.run_id, scene.seq, float(c * dx + s * dy), float(-s * dx + c * dy), float(yaw),
                      max(float(np.interp(el, ts, wspeed)), 0.0), mode=held.mode, mode_values=held.mode_values,
                      plan=plan.astype(np.float32), compute_ms=(time.perf_counter() - t0) * 1e3)

    def _search(self, scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """-> values [K] (mean discounted return per ego latent), ego trajectories [K, H, 4]
        (metres, ego frame), every rollout's positions [K, N, A, T+1, 2] (metres, ego frame)
        and the vehicle mask [A]."""
        torch = self._torch
        from planner_service.model.features import featurize, to_tensors
        from planner_service.world_model import advance, boxes_overlap, step_reward

        fc, rc, cfg = self.model.fc, self.reward, self.cfg
        scale = fc.scale_m
        K, N = cfg.ego_latents, cfg.samples
        B = K * N
        with torch.no_grad():
            f = to_tensors(featurize([scene], fc))
            ctx = self.model.encode_context(f)  # static tokens projected once per replan
            A = f["veh"].shape[1]
            D = self.model.cfg.latent
            # 1. propose: z [B, A, 1, D]; rollout b = k * N + n
            z_ego = torch.randn(K, D, generator=self._gen)
            z_oth = torch.randn(N, A, D, generator=self._gen)
            z = z_oth.repeat(K, 1, 1)
            z[:, 0] = z_ego.repeat_interleave(N, 0)
            z = z[:, :, None]
            vmask = f["veh_mask"].expand(B, -1)
            veh = f["veh"].expand(B, -1, -1).clone()
            route_xy = torch.as_tensor(scene.route[scene.route_mask, :2].astype(np.float32))
            road = torch.as_tensor(scene.road[scene.road_mask][:, :4].astype(np.float32))
            p = scene.pedestrians[scene.pedestrians_mask]
            peds = torch.as_tensor(p.astype(np.float32)) if len(p) else None
            ret = torch.zeros(B)
            done = torch.zeros(B, dtype=torch.bool)
            track = [veh[..., :2] * scale]
            ego0 = None
            for t in range(cfg.plan_steps):  # 2. simulate
                pred = self.model(dict(f, veh=veh, veh_mask=vmask), context=ctx, z=z)
                if t == 0:
                    ego0 = pred.mean[:, 0, 0]  # [B, H, 4] the ego's forecast at t = 0
                veh = advance(veh, pred.mean[:, :, 0, 0] * vmask[..., None])
                track.append(veh[..., :2] * scale)
                r, coll, _ = step_reward(veh, vmask, route_xy, scale, rc, road)  # 3. score
                if peds is not None:
                    t_s = (t + 1) * self.step_s
                    px = peds[:, 0] + peds[:, 3] * torch.cos(peds[:, 2]) * t_s
                    py = peds[:, 1] + peds[:, 3] * torch.sin(peds[:, 2]) * t_s
                    pb = torch.stack([px, py, peds[:, 2], peds[:, 4], peds[:, 5]], -1)
                    e = veh[:, 0]
                    eb = torch.stack([e[:, 0] * scale, e[:, 1] * scale, e[:, 2], e[:, 4] * scale, e[:, 5] * scale], -1)
                    coll = coll | boxes_overlap(eb[:, None], pb[None]).any(-1)
                new = coll & ~done
                ret += (rc.discount ** t) * torch.where(done, torch.zeros_like(r), r - rc.collision * new.float())
                done |= coll
            values = ret.view(K, N).mean(1).numpy()
            ego = ego0.view(K, N, -1, 4)[:, 0].double().numpy()  # the same for every n (no z of others in it)
            xy = torch.stack(track, 2).view(K, N, A, -1, 2)  # [K, N, A, T+1, 2] metres, ego frame
            m = f["veh_mask"][0].numpy()
        v0 = scene.ego_speed_mps
        traj = np.stack([ego[..., 0] * scale, ego[..., 1] * scale, ego[..., 2], v0 + ego[..., 3] * scale], -1)
        return values, traj, xy.numpy().astype(np.float32), m


@register("cvae")
def _cvae(**kw: Any) -> Planner:
    """Registered with p2dbm's benchmark settings (the same budget: K x N rollouts, the same
    replan period); the paper's K*N = 64 is --planner-kw samples=8 --planner-kw replan_every=1."""
    return CVAEPlanner(**{**BENCHMARK, **kw})
