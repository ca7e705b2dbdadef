"""The search's settings: one frozen config, its proposal profiles and its rollout switches
nested, built from the flat keys that `--planner-kw KEY=VALUE` gives (`P2DBMConfig.of`)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Mapping

from planner_service.planners.learned import CHECKPOINT_DIR
from planner_service.planners.options import OptionSet, from_dataclasses
from planner_service.planners.route_proposals import ProposalConfig, Tracker
from planner_service.rewards import REWARD_RANGES, RewardConfig

DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "cpu_multimodal.pt"  # the search's model unless a preset names another
OTHERS = ("reactive", "open_loop", "constant_velocity")


def _floats(v: Any) -> tuple[float, ...]:
    """--planner-kw gives numbers or strings ("1.5,3" or "1.5;3"); tuples come from code."""
    if isinstance(v, (int, float)):
        return (float(v),)
    if isinstance(v, str):
        return tuple(float(x) for x in v.replace(";", ",").split(",") if x.strip())
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class ProposalProfiles:
    """The route proposals' speed profiles (ours; used with P2DBMConfig.proposals)."""

    accels_mps2: tuple[float, ...] = ProposalConfig.accels_mps2
    lateral_offsets_m: tuple[float, ...] = ProposalConfig.lateral_offsets_m
    keep_lane_accels_mps2: tuple[float, ...] = ()  # where the route changes lanes: these profiles in the current lane
    follow_accels_mps2: tuple[float, ...] = ()
    """Empty = off: these profiles along the route as well, each kept behind the first vehicle
    the path runs into as if it kept its speed (ProposalConfig.follow_gap_m): merge into a gap
    and stop behind the car ahead of it, which no constant acceleration does."""
    follow_gap_m: float = 2.0  # ... how far behind that car's rear they stand
    follow_headway_s: float = 0.0  # ... plus this many seconds of that car's speed (a time headway)
    track_proposals: bool = False  # proposals as the ego would drive them (route_proposals.Tracker)
    curve_lat_accel_mps2: float = 0.0  # proposals slow for bends to sqrt(this / curvature) (0 = off)

    def __post_init__(self) -> None:
        for name in ("accels_mps2", "lateral_offsets_m", "keep_lane_accels_mps2", "follow_accels_mps2"):
            object.__setattr__(self, name, _floats(getattr(self, name)))
        if not (self.follow_gap_m >= 0 and self.follow_headway_s >= 0):
            raise ValueError("follow_gap_m and follow_headway_s must be >= 0")

    @property
    def proposal_config(self) -> ProposalConfig:
        return ProposalConfig(self.accels_mps2, self.lateral_offsets_m, curve_lat_accel_mps2=self.curve_lat_accel_mps2,
                              track=Tracker() if self.track_proposals else None)

    @property
    def follow_settings(self) -> dict[str, float]:
        """The follow profiles' ProposalConfig fields."""
        return {"follow_gap_m": self.follow_gap_m, "follow_headway_s": self.follow_headway_s}


@dataclass(frozen=True)
class RolloutSwitches:
    """How fast the rollouts run: exact speed switches and measured approximations (ours)."""

    prune_collided: bool = True  # collided rollouts leave the model's batch (exact)
    rollout_chunk: int = 0
    """Exact (0 = all rollouts in one batch): each closed-loop pass runs on chunks of this many
    rollouts, `rollout_threads` chunks at a time on Python threads, every torch op on one
    thread (the ops are small: two intra-op threads spend their time at the barriers, and a
    chunk's working set stays in cache). The chunks differ from one batch only in the padding
    of the slot lists (float rounding)."""
    rollout_threads: int = 1
    reactive_radius_m: float = 0.0
    """Approximation (0 = off, every vehicle reacts): vehicles farther than this from the ego at
    t = 0 replay their t = 0 forecast of their mode (open loop); the model is not run for them
    (their decoder, ~85 % of a pass, is skipped) but the reactive ones still see them at their
    replayed poses. Its price: tests/test_search_switches.py."""
    reach_margin_m: float = 0.0
    """Approximation (0 = off): as reactive_radius_m, for the vehicles whose t = 0 forecast (any
    of its K modes) never comes within this distance of any candidate's ego plan at the same
    step. Its price: tests/test_search_switches.py, benchmarks/bench_replan.py."""
    freeze_far: bool = False
    """Approximation (off): with reactive_radius_m or reach_margin_m, the vehicles that replay
    their forecast are not encoded again at each rollout step either: they enter every layer
    with their keys and values of the t = 0 pass, and have no slots of their own. Its price:
    tests/test_search_switches.py, benchmarks/bench_replan.py."""

    warm_plan: bool = False
    """Reuse across replans (off): the previous replan's chosen plan, shifted by the time since
    it and re-expressed in the current ego frame, is one more candidate (a proposal: its
    rollouts replay it; it comes last, so the other candidates keep their indices). Used where
    the previous replan is less than `plan_steps` model steps old. Its price:
    tests/test_search_reuse.py, benchmarks/bench_replan.py."""
    warm_modes: bool = False
    """Reuse across replans (off): every vehicle seen at the previous replan (as warm_plan says
    when) keeps the modes sampled for it then (matched by vehicle id; new vehicles draw theirs):
    the others' futures stay the same hypotheses from one replan to the next."""
    halve_after: int = 0
    """Approximation (0 = off): successive halving. After this many rollout steps, every
    candidate's partial value (its discounted return so far, blended with its worst sample's as
    worst_weight says) is compared with the best one's; candidates more than `halve_margin`
    below it (and, with halve_keep, all but the best halve_keep) leave the model's batch. A
    dropped candidate's value is its partial value, capped below every kept one's final value,
    so it is never chosen. Its price: tests/test_search_reuse.py, benchmarks/bench_replan.py."""
    halve_margin: float = 5.0  # ... in return units (a collision costs 20: a quarter of the samples colliding)
    halve_keep: int = 0  # ... and at most this many candidates go on (0 = no cap)

    def __post_init__(self) -> None:
        if self.halve_after < 0 or self.halve_margin < 0 or self.halve_keep < 0:
            raise ValueError("halve_after, halve_margin and halve_keep must be >= 0")
        if self.rollout_chunk < 0 or self.rollout_threads < 1 or self.reactive_radius_m < 0 or self.reach_margin_m < 0:
            raise ValueError("rollout_chunk, reactive_radius_m and reach_margin_m must be >= 0, rollout_threads >= 1")
        if self.freeze_far and not (self.reactive_radius_m or self.reach_margin_m):
            raise ValueError("freeze_far freezes the vehicles that replay their forecast: it needs reactive_radius_m "
                             "or reach_margin_m")


@dataclass(frozen=True)
class P2DBMConfig:
    samples: int = 8  # N samples per ego candidate (reference 4.1)
    plan_steps: int = 8  # T steps of 0.5 s (reference plan_T = 4 s)
    replan_every: int = 1  # ticks between replans (1 = every 0.1 s, as the reference)
    others: str = "reactive"  # how the other vehicles move in a rollout (see OTHERS)
    learned_modes: bool = True  # the model's K ego modes are candidates (the paper)
    proposals: bool = False  # route-following proposals are candidates (ours; their profiles: `profiles`)
    reselect_route: bool = True  # each rollout step re-selects the moved ego's route tokens (reference 4.2)
    lane_modes: bool = False
    """Ours (off = the paper): where the route leaves the ego's lane ahead, the K learned ego
    modes a second time, decoded and rolled out with the ego's own lane as their route, so that
    keeping the lane (and waiting for a gap) is a candidate beside the modes that follow the
    route: 2K learned candidates there, one more forecast and twice the rollouts."""
    worst_weight: float = 0.0
    """Ours (0 = the paper's mean return): a candidate's value is (1 - w) x its mean return over
    its N samples + w x its worst sample's, so that a candidate that collides in one draw of the
    others' modes is not chosen for how fast it is in the other draws."""
    profiles: ProposalProfiles = field(default_factory=ProposalProfiles)
    rollout: RolloutSwitches = field(default_factory=RolloutSwitches)
    reward: Any = None  # world_model.RewardConfig; None = the paper's merge weights

    def __post_init__(self) -> None:
        if self.samples < 1 or self.plan_steps < 1 or self.replan_every < 1:
            raise ValueError("samples, plan_steps and replan_every must be >= 1")
        if self.others not in OTHERS:
            raise ValueError(f"others must be one of {', '.join(OTHERS)}, got {self.others!r}")
        if not (self.learned_modes or self.proposals):
            raise ValueError("at least one candidate set: learned_modes or proposals")
        if not 0.0 <= self.worst_weight <= 1.0:
            raise ValueError(f"worst_weight must be in [0, 1], got {self.worst_weight}")
        if self.lane_modes and not self.learned_modes:
            raise ValueError("lane_modes decodes the learned ego modes a second time: it needs learned_modes")

    @classmethod
    def of(cls, **flat: Any) -> "P2DBMConfig":
        """The config from flat keys (`--planner-kw rollout_chunk=16 samples=8 lane_gap=true`):
        each key goes to the part that has it (the search, its profiles, its rollout switches,
        the reward weights); ValueError naming the valid keys for any other."""
        parts: dict[str, dict[str, Any]] = {"": {}, "profiles": {}, "rollout": {}, "reward": {}}
        owner = {**{f.name: "" for f in fields(cls) if f.name not in ("profiles", "rollout")},
                 **{f.name: "profiles" for f in fields(ProposalProfiles)},
                 **{f.name: "rollout" for f in fields(RolloutSwitches)},
                 **{f.name: "reward" for f in fields(RewardConfig)}}
        for key, value in flat.items():
            if key not in owner:
                raise ValueError(f"unknown search planner option {key!r}; valid: {', '.join(sorted(owner))}")
            parts[owner[key]][key] = value
        top = parts[""]
        reward = replace(top.pop("reward", None) or RewardConfig(), **parts["reward"])
        return cls(**top, profiles=ProposalProfiles(**parts["profiles"]), rollout=RolloutSwitches(**parts["rollout"]),
                   reward=reward)

    def flat(self) -> dict[str, Any]:
        """Every setting by its flat key (the reward as one dict), for info()."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("profiles", "rollout", "reward")}
        out.update(asdict(self.profiles), **asdict(self.rollout))
        out["reward"] = asdict(self.reward) if self.reward is not None else None
        return out


SEARCH_RANGES = {"samples": (1, None), "plan_steps": (1, None), "replan_every": (1, None), "worst_weight": (0, 1),
                 "follow_gap_m": (0, None), "follow_headway_s": (0, None), "curve_lat_accel_mps2": (0, None),
                 "rollout_chunk": (0, None), "rollout_threads": (1, None), "reactive_radius_m": (0, None),
                 "reach_margin_m": (0, None), "halve_after": (0, None), "halve_margin": (0, None),
                 "halve_keep": (0, None)}
"""--planner-kw bounds of the fields above (their __post_init__ checks the same)."""


def search_options(settings: Mapping[str, Any] | None = None) -> OptionSet:
    """Every flat key of P2DBMConfig.of, typed, with a preset's `settings` as the defaults; the
    whole configuration is checked by building it (torch-free)."""
    settings = dict(settings or {})
    opts = from_dataclasses(P2DBMConfig, ProposalProfiles, RolloutSwitches, RewardConfig,
                            ranges={**SEARCH_RANGES, **REWARD_RANGES}, choices={"others": OTHERS}, defaults=settings)
    return OptionSet(opts, lambda kw: P2DBMConfig.of(**{**settings, **kw}), checkpoint=True)
