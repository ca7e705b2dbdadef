"""The planner interface every planner implements (heuristic or learned), the error of a
planner that can no longer answer, and the checkpoint hash that `info()` reports."""
from __future__ import annotations

import abc
import hashlib
from pathlib import Path
from typing import Any

from planner_service.wire import Scene, Target


class Planner(abc.ABC):
    """`plan(scene) -> Target`, pure: no SUMO, no network. State lives per run (`reset`)."""

    name: str = "planner"

    def reset(self, run_id: str, seed: int) -> None:
        """Called when a new run starts (a new run_id). Seeds any randomness of the planner."""

    @abc.abstractmethod
    def plan(self, scene: Scene) -> Target:
        ...

    def info(self) -> dict[str, Any]:
        """JSON-able description: name, model, checkpoint hash (`file_sha256`), config."""
        return {"planner": self.name}


class PlannerUnavailable(RuntimeError):
    """The planner stopped answering (none alive, all died, or all hung) and no other instance
    could take over: the episode ends `planner_unavailable`."""


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (a checkpoint's identity in `info()`), read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
