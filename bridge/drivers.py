"""Who drives the ego in an episode: a planner (its Target through the PID stage and our
bicycle model, the ego placed in SUMO every tick) or, for the `sumo` planner, SUMO's own
driver model. `bridge.realtime` builds its wall-clock and latency drivers on `PlannerDrives`."""
from __future__ import annotations

from typing import Any

from bridge.ego import EgoParams, EgoState, PIDStage, step_bicycle
from bridge.sumo_world import SumoWorld
from planner_service.wire import Scene, Target

SUMO_PLANNER = "sumo"
"""The bridge-side driver: SUMO's Krauss car-following and LC2013 lane changes drive the ego."""


class PlannerDrives:
    """A planner drives: its Target goes through the PID stage and our bicycle model, and the
    bridge places the ego in SUMO every tick."""

    sumo_driven = False

    def __init__(self, planner: Any, name: str, params: EgoParams):
        self.planner, self.name, self.params = planner, name, params
        self.pid = PIDStage(params)
        self.state = EgoState(0.0, 0.0, 0.0, 0.0)

    def start(self, world: SumoWorld, pose: EgoState, run_id: str, seed: int) -> dict:
        """Place the ego, reset the planner; returns the planner's info for episode.json."""
        self.state = pose
        world.place_ego(pose.x_m, pose.y_m, pose.yaw_rad, 0.0, self.params.length_m)
        self.planner.reset(run_id, seed)
        info = getattr(self.planner, "info", None)
        return info() if callable(info) else {"planner": self.name}

    def pose(self, world: SumoWorld) -> EgoState:
        return self.state

    def plan(self, scene: Scene) -> Target | None:
        return self.planner.plan(scene)

    def act(self, world: SumoWorld, target: Target, dt_s: float) -> None:
        accel, steer = self.pid.control(self.state, target.x_m, target.y_m, target.yaw_rad, target.speed_mps, dt_s,
                                         has_plan=len(target.plan) > 0)
        self.state = step_bicycle(self.state, accel, steer, dt_s, self.params)
        world.place_ego(self.state.x_m, self.state.y_m, self.state.yaw_rad, self.state.speed_mps, self.params.length_m)

    def left_world(self, world: SumoWorld) -> bool:
        return False

    def stats(self) -> dict[str, Any]:
        stats = getattr(self.planner, "stats", None)
        return stats() if callable(stats) else {}


class SumoDrives:
    """The `sumo` planner: SUMO's own driver model (Krauss + LC2013) drives the ego."""

    sumo_driven = True

    def start(self, world: SumoWorld, pose: EgoState, run_id: str, seed: int) -> dict:
        return {"planner": SUMO_PLANNER, "model": "SUMO Krauss + LC2013 (bridge-side)"}

    def pose(self, world: SumoWorld) -> EgoState:
        return EgoState(*world.ego_pose())

    def plan(self, scene: Scene) -> Target | None:
        return None

    def act(self, world: SumoWorld, target: Target | None, dt_s: float) -> None:
        pass

    def left_world(self, world: SumoWorld) -> bool:
        """SUMO removes its ego at the end of its route."""
        return not world.ego_present()

    def stats(self) -> dict[str, Any]:
        return {}
