"""Live monitoring: the bridge publishes every scene, target and the outcome of a run on
`<ns>/sim/<run_id>/{scene,target,outcome}` (`p2dbm watch` and recorders subscribe).

Puts use congestion control DROP: a slow subscriber never slows the simulation down."""
from __future__ import annotations

import json
from typing import Any

import zenoh

from planner_service import wire


class MonitorHook:
    """Episode hook: publishes scene (msgpack scene/1), target (target/1), outcome (JSON)."""

    def __init__(self, session: Any, namespace: str = wire.DEFAULT_NAMESPACE):
        self.session, self.namespace = session, namespace
        self._pubs: dict[str, Any] = {}

    def _publisher(self, run_id: str, kind: str, encoding: str) -> Any:
        key = wire.sim_key(self.namespace, run_id, kind)
        if key not in self._pubs:
            self._pubs[key] = self.session.declare_publisher(
                key, encoding=encoding, congestion_control=zenoh.CongestionControl.DROP)
        return self._pubs[key]

    def on_start(self, run_id: str, scenario: str, seed: int, config: dict) -> None:
        self._run_id = run_id

    def on_scene(self, scene: wire.Scene) -> None:
        self._publisher(scene.run_id, "scene", wire.SCENE_ENCODING).put(wire.encode_scene(scene))

    def on_target(self, scene: wire.Scene, target: wire.Target) -> None:
        self._publisher(scene.run_id, "target", wire.TARGET_ENCODING).put(wire.encode_target(target))

    def on_end(self, result: dict) -> None:
        run_id = result.get("run_id", getattr(self, "_run_id", ""))
        keep = ("run_id", "scenario", "seed", "planner", "outcome", "detail", "sim_time_s", "ticks",
                "distance_m", "mean_speed_mps")
        body = json.dumps({k: result.get(k) for k in keep}, default=str)
        self._publisher(run_id, "outcome", wire.OUTCOME_ENCODING).put(body)
        for pub in self._pubs.values():
            pub.undeclare()
        self._pubs.clear()
