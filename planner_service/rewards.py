"""The search's reward weights (torch-free: `--planner-kw` is typed against them before any
planner is built; planner_service.world_model uses them and re-exports RewardConfig)."""
from __future__ import annotations

from dataclasses import dataclass

REWARD_RANGES = {"ped_substeps": (1, None), "veh_substeps": (1, None), "discount": (0, 1, True)}
"""--planner-kw bounds of the fields below (RewardConfig.__post_init__ checks the same)."""


@dataclass(frozen=True)
class RewardConfig:
    """Reward weights for merges (paper IV / reference 4.1: beta_coll 20, beta_lane 0.1,
    beta_speed 1, beta_light 0) and the discount (reference: 0.95, undocumented in the paper)."""

    collision: float = 20.0
    lane: float = 0.1
    speed: float = 1.0
    discount: float = 0.95
    lane_norm_m: float = 2.0  # reference: a fixed 2 m (0.5 x a 4 m lane)
    lane_gap: bool = False
    """Ours (off: the boxes alone): SUMO's own collision rule for our remote-controlled ego as
    well. SUMO places the ego on the lane under its front-bumper centre and counts a collision
    with a vehicle on that lane as soon as their gap along the lane is negative, however far
    apart the two boxes still are sideways: an ego that cuts in at 16 degrees "hits" the car
    whose nose is beside its rear the moment its front crosses the lane line (lane_drop_zipper
    seed 165: the boxes 0.5 m apart). So a vehicle also counts as hit when the ego's front-
    bumper centre lies within half its lane's width of the vehicle's axis (the lane read at the
    road point nearest the vehicle at t = 0), the two headed within LANE_GAP_DEG of each other,
    and the ego's length behind that point overlaps the vehicle's length along its axis."""
    ped_substeps: int = 5
    """Ours: pedestrian hits are tested at this many poses per step (see `pedestrian_hits`)."""
    veh_substeps: int = 1
    """Ours (1 = the paper: vehicles are tested at the model's 0.5 s steps only): vehicle hits
    are also tested at veh_substeps - 1 poses in between, every vehicle moved linearly in
    position and heading from its previous state (see `vehicle_hits`). An ego that cuts in
    6 m/s faster than a queue moves 3 m past it per step: the corner that clips a car's nose in
    between is never seen at the steps alone."""
    ped_margin_m: float = 0.0
    offroad_margin_m: float = 0.5
    """Our addition (not in the paper): a rollout whose ego centre is this far outside every
    lane counts like a collision (the bridge ends such episodes as `offroad`; CARLA's merges
    did not, and a short-trained model proposes some corner-cutting ego modes)."""
    limit_from_road: bool = False
    """Ours (False = the paper's rollouts, where every state keeps the speed limit of t = 0):
    the speed term's limit is the one of the road point nearest to the ego's rolled-out
    position. An ego on a 80 km/h ramp that leads into a 40 km/h zone then sees that driving
    on at 80 km/h into the zone scores worse, instead of being rewarded for it all horizon long."""
    def __post_init__(self) -> None:
        if self.ped_substeps < 1 or self.veh_substeps < 1:
            raise ValueError("ped_substeps and veh_substeps must be >= 1")
        if not 0 < self.discount <= 1:
            raise ValueError("discount must be in (0, 1]")
