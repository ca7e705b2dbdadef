"""The continuous-latent baseline (paper V, Table I "CVAE"; reference 5): the closed-loop
search of `p2dbm`, but behaviours are Gaussian latents of the cvae model instead of discrete modes.

Every replan, as a visible pipeline (`CVAEPlanner.search`):
  1. propose: K ego latents and N latents per other vehicle, all drawn from the prior
     N(0, I); rollout (k, n) pairs ego latent k with the others' draw n, so every ego
     candidate faces the same N futures (common random numbers, as p2dbm),
  2. simulate: the K*N rollouts advance together, T steps of 0.5 s, each step one batched
     forward pass with every vehicle's latent held fixed; each vehicle's first predicted step
     is written back (the world model of planner_service.world_model); a rollout that has
     collided leaves the batch (exact: nothing after its collision counts),
  3. score: the p2dbm reward (collision, lane, speed; off the road counts as a collision;
     pedestrians at constant velocity),
  4. select: the ego latent with the best mean return; its forecast's first waypoint (0.5 s
     ahead) is the Target.
The MPC around the search (replan every `replan_every` ticks, follow the held plan in
between, reset) is the search planner's (search/mpc.py). The budget equals p2dbm's: K ego candidates x N
samples (the paper: 8 x 8 = 64; registered with p2dbm's benchmark settings, N = 4 and a
replan every 0.5 s). torch is imported only when a planner is built.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from planner_service.model.features import featurize, to_tensors
from planner_service.planners import register
from planner_service.planners.base import Planner
from planner_service.planners.options import OptionSet, from_dataclasses
from planner_service.planners.learned import CHECKPOINT_DIR, load_variant
from planner_service.planners.p2dbm import BENCHMARK
from planner_service.planners.search.mpc import RecedingHorizon
from planner_service.planners.search.selection import SearchTrace, select
from planner_service.wire import Scene

DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "cpu_cvae.pt"


@dataclass(frozen=True)
class CVAEConfig:
    ego_latents: int = 8  # K ego candidates (p2dbm: K = 8 modes)
    samples: int = 8  # N draws of the others' latents (p2dbm: N samples per ego mode)
    plan_steps: int = 8  # T steps of 0.5 s
    replan_every: int = 1  # ticks between replans

    def __post_init__(self) -> None:
        if min(self.ego_latents, self.samples, self.plan_steps, self.replan_every) < 1:
            raise ValueError("ego_latents, samples, plan_steps and replan_every must be >= 1")


class CVAEPlanner(RecedingHorizon):
    """The search planner's MPC (plan, the held plan between replans, reset) around the latent
    search below."""

    name = "cvae"

    def __init__(self, checkpoint: str | Path | None = None, name: str = "cvae", **overrides: Any):
        import torch  # torch and the world model (torch) load only when a planner is built

        from planner_service.world_model import RewardConfig

        self.name = name
        reward_keys = {f.name for f in fields(RewardConfig)}  # reward weights, as p2dbm's options
        reward_kw = {k: overrides.pop(k) for k in list(overrides) if k in reward_keys}
        self.cfg = CVAEConfig(**overrides)
        self.reward = replace(RewardConfig(), **reward_kw)
        self.path, loaded = load_variant(checkpoint, DEFAULT_CHECKPOINT, "cvae", "cvae")
        self.model, self.meta, self.sha256 = loaded.model, loaded.meta, loaded.sha256
        self._torch = torch
        self._gen = torch.Generator().manual_seed(0)
        self._held = None
        self.last_search: SearchTrace | None = None  # the last replan, for pictures
        self.step_s = self.model.fc.step_s

    def info(self) -> dict[str, Any]:
        return {"planner": self.name, "model": f"P2DBM cvae latent={self.model.cfg.latent}",
                "checkpoint": str(self.path), "checkpoint_sha256": self.sha256,
                "config": {**asdict(self.cfg), "reward": asdict(self.reward)}, "git_commit": self.meta.get("git_commit", "")}

    def search(self, scene: Scene) -> tuple[int, np.ndarray, np.ndarray]:
        """One replan: -> (the chosen ego latent, values [K] (mean discounted return per ego
        latent), the ego latents' trajectories [K, H, 4] (metres, ego frame: x, y, yaw, speed))."""
        torch = self._torch
        fc, cfg = self.model.fc, self.cfg
        scale = fc.scale_m
        K, N = cfg.ego_latents, cfg.samples
        with torch.inference_mode():
            f = to_tensors(featurize([scene], fc))
            ctx = self.model.encode_context(f)  # static tokens projected once per replan
            A = f["veh"].shape[1]
            D = self.model.cfg.latent
            # 1. propose: z [B, A, 1, D]; rollout b = k * N + n
            z_ego = torch.randn(K, D, generator=self._gen)
            z_oth = torch.randn(N, A, D, generator=self._gen)
            z = z_oth.repeat(K, 1, 1)
            z[:, 0] = z_ego.repeat_interleave(N, 0)
            ret, ego0, track = self._rollouts(scene, f, ctx, z[:, :, None])  # 2. and 3.
            best, values = select(ret, N)  # 4.
            ego = ego0.view(K, N, -1, 4)[:, 0].double().numpy()  # the same for every n (no z of others in it)
            xy = torch.stack(track, 2).view(K, N, A, -1, 2)  # [K, N, A, T+1, 2] metres, ego frame
            m = f["veh_mask"][0].numpy()
        v0 = scene.ego_speed_mps
        traj = np.stack([ego[..., 0] * scale, ego[..., 1] * scale, ego[..., 2], v0 + ego[..., 3] * scale], -1)
        # for pictures, in process only (not on the wire): every ego candidate, the chosen one's rollouts
        self.last_search = SearchTrace(scene.seq, traj.astype(np.float32), values.astype(np.float32), best,
                                       xy[best].numpy().astype(np.float32).transpose(0, 2, 1, 3), m)
        return best, values, traj

    def _rollouts(self, scene: Scene, f: dict, ctx: Any, z: Any) -> tuple[Any, Any, list]:
        """2. simulate the B rollouts of latents z [B, A, 1, D] that have not collided, 3. score
        them -> (discounted returns [B], the ego's t = 0 forecast [B, H, 4], every step's
        positions [B, A, 2] in metres)."""
        torch = self._torch
        from planner_service.world_model import advance, boxes_overlap, road_tensor, step_reward  # torch, as above

        rc, scale, steps = self.reward, self.model.fc.scale_m, self.cfg.plan_steps
        B = z.shape[0]
        vmask = f["veh_mask"].expand(B, -1)
        veh = f["veh"].expand(B, -1, -1).clone()
        route_xy = torch.as_tensor(scene.route[scene.route_mask, :2].astype(np.float32))
        road = road_tensor(scene)
        p = scene.pedestrians[scene.pedestrians_mask]
        peds = torch.as_tensor(p.astype(np.float32)) if len(p) else None
        ret = torch.zeros(B)
        done = torch.zeros(B, dtype=torch.bool)
        track = [veh[..., :2] * scale]
        ego0 = None
        for t in range(steps):
            run = ~done
            if run.all():
                pred = self.model(dict(f, veh=veh, veh_mask=vmask), context=ctx, z=z)
                veh = advance(veh, pred.mean[:, :, 0, 0] * vmask[..., None])
            elif not run.any():  # every rollout has collided: nothing later counts
                track += [veh[..., :2] * scale] * (steps - t)
                break
            else:
                pred = self.model(dict(f, veh=veh[run], veh_mask=vmask[run]), context=ctx, z=z[run])
                veh = veh.clone()
                veh[run] = advance(veh[run], pred.mean[:, :, 0, 0] * vmask[run][..., None])
            if t == 0:
                ego0 = pred.mean[:, 0, 0]  # [B, H, 4] the ego's forecast at t = 0
            track.append(veh[..., :2] * scale)
            r, coll, _ = step_reward(veh, vmask, route_xy, scale, rc, road)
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
        return ret, ego0, track


def _cvae_options() -> OptionSet:
    from planner_service.rewards import REWARD_RANGES, RewardConfig  # torch-free

    ranges = {**REWARD_RANGES, **{k: (1, None) for k in ("ego_latents", "samples", "plan_steps", "replan_every")}}
    opts = from_dataclasses(CVAEConfig, RewardConfig, ranges=ranges, defaults=BENCHMARK)
    reward = {f.name for f in fields(RewardConfig)}
    return OptionSet(opts, lambda kw: (CVAEConfig(**{**BENCHMARK, **{k: v for k, v in kw.items() if k not in reward}}),
                                       RewardConfig(**{k: v for k, v in kw.items() if k in reward})), checkpoint=True)


@register("cvae", options=_cvae_options)
def _cvae(**kw: Any) -> Planner:
    """Registered with p2dbm's benchmark settings (the same budget: K x N rollouts, the same
    replan period); the paper's K*N = 64 is --planner-kw samples=8 --planner-kw replan_every=1."""
    return CVAEPlanner(**{**BENCHMARK, **kw})
