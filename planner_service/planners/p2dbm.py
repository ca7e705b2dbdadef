"""The registered search planners: frozen, named presets of the search's parts
(planners/search/), each with the line that says where its measurement lives. Why each number
is what it is: docs/experiments/planner-presets.md.

`--planner-kw KEY=VALUE` overrides any flat key of a preset (P2DBMConfig.of). The search's
modules import torch, so a planner is built (and torch imported) only when one is made.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

from planner_service.planners import register
from planner_service.planners.base import Planner
from planner_service.planners.learned import CHECKPOINT_DIR
from planner_service.planners.search.config import DEFAULT_CHECKPOINT, P2DBMConfig, search_options

__all__ = ["BENCHMARK", "DEFAULT_CHECKPOINT", "P2DBMConfig", "PRESETS", "Preset", "ROUTEFRAME_CHECKPOINT", "build"]

# The benchmark's settings (results/benchmark/): N = 4 samples per candidate and a replan every
# 0.5 s (the model's step), holding the plan in between, so that the 200-episode grid fits this
# CPU. The paper's: --planner-kw samples=8 --planner-kw replan_every=1.
BENCHMARK = MappingProxyType({"samples": 4, "replan_every": 5})
ROUTEFRAME_CHECKPOINT = CHECKPOINT_DIR / "cpu_multimodal_routeframe_relax.pt"


@dataclass(frozen=True)
class Preset:
    """A registered search planner: flat settings (P2DBMConfig.of) on a checkpoint."""

    name: str
    provenance: str  # what it is, and where its measurement lives
    settings: Mapping[str, Any]
    checkpoint: Path | None = None  # None: DEFAULT_CHECKPOINT


def _frozen(**settings: Any) -> Mapping[str, Any]:
    return MappingProxyType({**BENCHMARK, **settings})


PRESETS = {p.name: p for p in (
    Preset("p2dbm", "the paper's planner: the K learned ego modes, the reactive learned others; Table I, "
           "results/benchmark/p2dbm", _frozen()),
    Preset("open_loop", "the open-loop baseline (reference 5): every vehicle replays its t = 0 forecast; "
           "results/benchmark/open_loop", _frozen(others="open_loop")),
    Preset("p2dbm_route", "ours: route proposals, lane keeping and follow profiles as the ego drives them, "
           "SUMO's collision rule; docs/experiments/planner-presets.md", _frozen(
               proposals=True, learned_modes=False, keep_lane_accels_mps2=(-7.0, -3.0, 0.0, 2.0),
               ped_margin_m=1.0, worst_weight=0.5, track_proposals=True, curve_lat_accel_mps2=3.0, lane_gap=True,
               veh_substeps=5, follow_accels_mps2=(1.5, 3.0), follow_headway_s=1.0)),
    Preset("p2dbm_rf", "the paper's search on the route-frame checkpoint, N = 8, reach approximation, lane "
           "modes; docs/experiments/planner-presets.md", _frozen(
               samples=8, reach_margin_m=10.0, rollout_chunk=16, limit_from_road=True, lane_modes=True,
               worst_weight=0.5), ROUTEFRAME_CHECKPOINT),
)}


def build(preset: Preset, **kw: Any) -> Planner:
    """The preset's planner, with `kw` (flat keys, checkpoint=, name=) over its settings."""
    from planner_service.planners.search.planner import P2DBMPlanner  # torch: loaded only when a planner is built

    return P2DBMPlanner(**{"checkpoint": preset.checkpoint, "name": preset.name, **preset.settings, **kw})


for _preset in PRESETS.values():
    register(_preset.name, options=lambda preset=_preset: search_options(preset.settings))(
        lambda preset=_preset, **kw: build(preset, **kw))
