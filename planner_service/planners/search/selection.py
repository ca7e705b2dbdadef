"""Step 5 of the search: every candidate's value from its samples' returns, the best one, and
the trace of the last replan for pictures."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


def select(returns: Any, samples: int, worst_weight: float = 0.0) -> tuple[int, np.ndarray]:
    """returns [C * N] (torch, candidate-major) -> (the best candidate, values [C]: the mean
    return of every candidate over its samples, blended with its worst sample's return by
    worst_weight)."""
    r = returns.view(-1, samples)
    values = r.mean(1)
    if worst_weight:
        values = (1.0 - worst_weight) * values + worst_weight * r.min(1).values
    values = values.numpy()
    return int(np.argmax(values)), values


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
