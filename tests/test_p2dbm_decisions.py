"""P2DBM decisions on constructed scenes (no SUMO, no checkpoint): the search picks the one
candidate that avoids a collision, and never one that leaves the road.

The scene: a straight two-lane road along +x (lanes at y = 0 and y = 3.5, 3.5 m wide), the ego
at 10 m/s in the right lane, a stopped car 30 m ahead of it in the same lane. A stub model
stands in for the network: every vehicle's mode k moves by a fixed step per 0.5 s in its own
frame, so the outcome of every candidate is known in advance.
"""
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from planner_service.model.config import FeatureConfig  # noqa: E402
from planner_service.model.network import Prediction  # noqa: E402
from planner_service.planners.search.candidates import propose  # noqa: E402
from planner_service.planners.search.config import P2DBMConfig  # noqa: E402
from planner_service.planners.search.forecast import forecast  # noqa: E402
from planner_service.planners.search.rollout import simulate  # noqa: E402
from planner_service.planners.search.scoring import score  # noqa: E402
from planner_service.planners.search.selection import select  # noqa: E402
from planner_service.wire import CAPS, empty_scene  # noqa: E402
from planner_service.world_model import Judge, RewardConfig  # noqa: E402

FC = FeatureConfig()


def road_scene():
    s = empty_scene("decide", 0, CAPS)
    s.vehicles[:2] = [(0.0, 0.0, 0.0, 10.0, 4.5, 1.8, 13.9), (30.0, 0.0, 0.0, 0.0, 4.5, 1.8, 13.9)]
    s.vehicles_mask[:2] = True
    s.vehicle_ids[:2] = (0, 1)
    xs = np.arange(-40.0, 120.0, 4.0)
    for lane, y in enumerate((0.0, 3.5)):
        rows = slice(lane * len(xs), (lane + 1) * len(xs))
        s.road[rows, 0], s.road[rows, 1], s.road[rows, 3], s.road[rows, 7] = xs, y, 3.5, 13.9
        s.road_mask[rows] = True
    q = np.arange(0.0, 100.0, 4.0)
    s.route[: len(q), 0], s.route[: len(q), 3] = q, 3.5
    s.route_mask[: len(q)] = True
    s.goal[:] = (100.0, 0.0, 0.0)
    s.ego_world[:] = (0.0, 0.0, 0.0, 10.0)
    return s


class StubModel:
    """The ego's mode k moves steps[k] = (dx, dy, dyaw, dspeed) metres per 0.5 s in its own
    frame (its speed never below 0); every other vehicle stays where it is."""

    fc = FC

    def __init__(self, ego_steps_m):
        self.ego = torch.tensor(ego_steps_m, dtype=torch.float32)  # [K, 4] metres
        self.ego[:, [0, 1, 3]] /= FC.scale_m

    def encode_context(self, feats):
        return None

    def __call__(self, feats, context=None):
        B, A = feats["veh"].shape[:2]
        K, H = self.ego.shape[0], FC.horizon
        mean = torch.zeros(B, A, K, H, 4)
        h = torch.arange(1, H + 1, dtype=torch.float32)[:, None]
        mean[:, 0] = self.ego[:, None] * h  # the ego's modes; others stand still
        dv = torch.maximum(self.ego[None, :, 3], -feats["veh"][:, 0, 3:4])  # [B, K] never below 0 m/s
        mean[:, 0, :, :, 3] = dv[:, :, None]
        return Prediction(mean, torch.ones_like(mean), torch.zeros(B, A, K))

    def rollout_step(self, veh, vmask, ctx, z, decode=None):
        mean = self({"veh": veh}).mean
        out = mean[torch.arange(len(z))[:, None], torch.arange(z.shape[1])[None], z, 0]
        return out if decode is None else out[:, decode]


def search(model, cfg):
    scene = road_scene()
    gen = torch.Generator().manual_seed(0)
    fc = forecast(model, scene)
    cand = propose(fc, scene, cfg, FC.scale_m, FC.step_s, gen)
    states = simulate(model, fc, cand, cfg.plan_steps, cfg.others, FC.step_s)
    B = cand.z.shape[0]
    vmask = fc.feats["veh_mask"].expand(B, -1)
    returns = score(fc.feats["veh"].expand(B, -1, -1), states, vmask, Judge.of(scene, FC.scale_m, FC.step_s, RewardConfig()))
    return select(returns, cand.samples)


def test_only_the_free_learned_mode_is_chosen():
    """Mode 0 keeps 10 m/s into the stopped car (the best speed reward until it hits), mode 1
    stops at once, mode 2 swerves off the road: only mode 1 is free."""
    model = StubModel([(5.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, -10.0), (4.0, 4.0, 0.0, 0.0)])
    best, values = search(model, P2DBMConfig.of(samples=2, plan_steps=8))
    assert best == 1, values
    assert values[0] < values[1] - 10 and values[2] < values[1] - 10  # both pay the collision


def test_only_the_braking_proposal_is_chosen():
    """Route proposals: keeping speed or accelerating hits the car 30 m ahead; a lane change
    to the left (3.5 m) avoids it and stays on the road; one 7 m to the left leaves the road.
    Braking hard or the lane change are free; the lane change keeps its speed and wins."""
    model = StubModel([(0.0, 0.0, 0.0, 0.0)])
    cfg = P2DBMConfig.of(samples=1, plan_steps=8, learned_modes=False, proposals=True, others="constant_velocity",
                      accels_mps2=(-7.0, 0.0, 3.0), lateral_offsets_m=(0.0,))
    best, values = search(model, cfg)
    assert best == 0, values  # on the route only braking (-7 m/s^2: stops in 7.1 m) is free
    cfg = P2DBMConfig.of(samples=1, plan_steps=8, learned_modes=False, proposals=True, others="constant_velocity",
                      accels_mps2=(-7.0, 0.0), lateral_offsets_m=(0.0, 3.5, 7.0))
    best, values = search(model, cfg)
    # candidates: (-7, 0 m), (0, 0 m), (-7, 3.5 m), (0, 3.5 m), (-7, 7 m), (0, 7 m)
    assert best == 3, values  # the lane change at speed
    assert values[5] < values[3] - 10 and values[1] < values[3] - 10  # off the road / into the car pay


def test_a_pedestrian_between_two_steps_is_hit():
    """At 20 m/s the ego moves 10 m per 0.5 s step: a pedestrian standing where its centre
    passes half-way is missed by a test at the steps (the ego's box is 4.5 m long) and caught
    by the test at sub-steps."""
    from planner_service.world_model import pedestrian_hits

    s = FC.scale_m
    ego0 = torch.tensor([[-5.0 / s, 0.0, 0.0, 10.0 / s, 4.5 / s, 1.8 / s, 13.9 / s]])
    ego1 = ego0.clone()
    ego1[0, 0] = 5.0 / s  # the centre moves from -5 m to 5 m: the box spans [-7.25, -2.75], then [2.75, 7.25]
    ped = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.5, 0.5]])
    assert not pedestrian_hits(ego1, ped, 0.5, s) and not pedestrian_hits(ego0, ped, 0.0, s)
    assert pedestrian_hits(ego1, ped, 0.5, s, prev_ego=ego0, step_s=0.5, substeps=5)


def test_a_corner_clipped_between_two_steps_is_hit():
    """An ego 6 m/s faster than a queue car cuts in ahead of it, moving 3 m along and 1 m
    across per 0.5 s step: at both steps the boxes are apart, half-way between the ego's rear
    corner overlaps the car's nose. The test at the steps misses it, veh_substeps=5 catches
    it; a heading that wraps at +-pi is interpolated the short way round (no false hit)."""
    from planner_service.world_model import Judge, vehicle_hits_between

    s = FC.scale_m

    def state(ego_x, ego_y, yaw=0.0, other_x=0.0, other_y=2.6):
        v = torch.zeros(1, 2, 7)
        v[0, 0] = torch.tensor([ego_x / s, ego_y / s, yaw, 7.0 / s, 4.5 / s, 1.8 / s, 13.9 / s])
        v[0, 1] = torch.tensor([other_x / s, other_y / s, yaw, 1.0 / s, 4.5 / s, 1.8 / s, 13.9 / s])
        return v

    prev, nxt = state(2.0, 0.4), state(5.5, 1.4)  # ego rear at -0.25 -> 3.25; the car's nose at 2.25
    vmask = torch.ones(1, 2, dtype=torch.bool)
    judge = Judge(torch.zeros(0, 2), torch.zeros(0, 5), None, s, 0.5, RewardConfig())
    judge5 = Judge(torch.zeros(0, 2), torch.zeros(0, 5), None, s, 0.5, RewardConfig(veh_substeps=5))
    assert not judge.collided(prev, prev, vmask, 0) and not judge.collided(prev, nxt, vmask, 0)
    assert judge5.collided(prev, nxt, vmask, 0)
    assert bool(judge5.reward(prev, nxt, vmask, 0)[1])
    # side by side in two lanes, facing -x across the +-pi seam: apart all along (turned the
    # long way round, a quarter of the way the boxes would stand across the lanes and touch)
    far, near = state(-5.0, 0.0, yaw=3.1, other_x=-5.0, other_y=2.2), state(-8.0, 0.0, yaw=-3.1, other_x=-8.0, other_y=2.2)
    assert not vehicle_hits_between(far, near, vmask, s, RewardConfig(veh_substeps=5))
    long_way = far + 0.25 * (near - far)
    assert judge.collided(long_way, long_way, vmask, 0)
    with pytest.raises(ValueError, match="veh_substeps"):
        RewardConfig(veh_substeps=0)


def test_lane_keeping_proposals_hold_the_ego_lane_where_the_route_leaves_it():
    """The route changes to the left lane at once; the ego's own lane goes on through a
    junction from x = 40 m: the lane-keeping proposals stay in the ego's lane and drive on."""
    scene = road_scene()
    scene.vehicles_mask[1] = False  # no car ahead
    scene.road[:40][scene.road[:40, 0] >= 40.0, 4] = 1.0  # the right lane's points from 40 m: a junction
    scene.route[:, 1] = np.where(scene.route[:, 0] >= 8.0, 3.5, scene.route[:, 0] / 8.0 * 3.5)
    cfg = P2DBMConfig.of(samples=1, plan_steps=8, learned_modes=False, proposals=True, accels_mps2=(0.0,),
                      keep_lane_accels_mps2=(0.0, 2.0))
    fc = forecast(StubModel([(0.0, 0.0, 0.0, 0.0)]), scene)
    cand = propose(fc, scene, cfg, FC.scale_m, FC.step_s, torch.Generator().manual_seed(0))
    keep = cand.plans[1:]  # [the route proposal, then the two lane-keeping ones]
    assert len(keep) == 2 and np.allclose(keep[:, :, 1], 0.0, atol=1e-6)  # in the ego's lane
    assert np.all(keep[:, -1, 0] >= 39.0)


def test_worst_weight_prefers_the_candidate_that_is_safe_in_every_draw():
    """Candidate 0 is fast in three draws and collides in the fourth, candidate 1 is slower and
    free in all four: the paper's mean picks 0, the worst-sample blend picks 1."""
    returns = torch.tensor([6.0, 6.0, 6.0, -5.0, 2.5, 2.5, 2.5, 2.5])  # means 3.25 and 2.5
    best, values = select(returns, 4)
    assert best == 0 and values.tolist() == [3.25, 2.5]
    best, values = select(returns, 4, worst_weight=0.5)
    assert best == 1 and values.tolist() == [-0.875, 2.5]
    with pytest.raises(ValueError, match="worst_weight"):
        P2DBMConfig(worst_weight=1.5)


def test_the_follow_proposal_stops_behind_the_standing_car_and_beats_braking_at_once():
    """The car 30 m ahead stands: keeping 10 m/s hits it, braking at 7 m/s^2 stands 23 m short
    of it; the follow profile keeps speed and brakes at 3 m/s^2 to stand 2 m behind it: free,
    and faster for longer, so it is chosen."""
    model = StubModel([(0.0, 0.0, 0.0, 0.0)])
    cfg = P2DBMConfig.of(samples=1, plan_steps=8, learned_modes=False, proposals=True, others="constant_velocity",
                      accels_mps2=(-7.0, 0.0), follow_accels_mps2=(0.0,))
    best, values = search(model, cfg)
    assert len(values) == 3 and best == 2, values
    assert values[1] < values[2] - 10  # keeping speed pays the collision
