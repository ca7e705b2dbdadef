"""The planner interface every planner implements (heuristic or learned)."""
from __future__ import annotations

import abc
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
        """JSON-able description: name, model, checkpoint hash, config."""
        return {"planner": self.name}
