"""Step 4 of the search: the discounted reward of every rollout (the paper's merge weights:
collision, lane, speed; leaving the road counts as a collision, ours), from the world model's
judge (planner_service.world_model.Judge)."""
from __future__ import annotations

from typing import Any

import torch


def score(start: Any, states: Any, vmask: Any, judge: Any) -> Any:
    """start [B, A, 7] the planned scene, states [T, B, A, 7] the rollouts -> discounted return
    [B] of every rollout; a collision (or leaving the road) costs rc.collision once and ends
    the rollout's reward."""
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
