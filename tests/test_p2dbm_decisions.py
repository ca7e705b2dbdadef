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
from planner_service.planners import p2dbm  # noqa: E402
from planner_service.planners.p2dbm import P2DBMConfig  # noqa: E402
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
    fc = p2dbm.forecast(model, scene)
    cand = p2dbm.propose(fc, scene, cfg, FC.scale_m, FC.step_s, gen)
    states = p2dbm.simulate(model, fc, cand, cfg.plan_steps, cfg.others, FC.step_s)
    B = cand.z.shape[0]
    vmask = fc.feats["veh_mask"].expand(B, -1)
    returns = p2dbm.score(fc.feats["veh"].expand(B, -1, -1), states, vmask, Judge.of(scene, FC.scale_m, FC.step_s, RewardConfig()))
    return p2dbm.select(returns, cand.samples)


def test_only_the_free_learned_mode_is_chosen():
    """Mode 0 keeps 10 m/s into the stopped car (the best speed reward until it hits), mode 1
    stops at once, mode 2 swerves off the road: only mode 1 is free."""
    model = StubModel([(5.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, -10.0), (4.0, 4.0, 0.0, 0.0)])
    best, values = search(model, P2DBMConfig(samples=2, plan_steps=8))
    assert best == 1, values
    assert values[0] < values[1] - 10 and values[2] < values[1] - 10  # both pay the collision


def test_only_the_braking_proposal_is_chosen():
    """Route proposals: keeping speed or accelerating hits the car 30 m ahead; a lane change
    to the left (3.5 m) avoids it and stays on the road; one 7 m to the left leaves the road.
    Braking hard or the lane change are free; the lane change keeps its speed and wins."""
    model = StubModel([(0.0, 0.0, 0.0, 0.0)])
    cfg = P2DBMConfig(samples=1, plan_steps=8, learned_modes=False, proposals=True, others="constant_velocity",
                      accels_mps2=(-7.0, 0.0, 3.0), lateral_offsets_m=(0.0,))
    best, values = search(model, cfg)
    assert best == 0, values  # on the route only braking (-7 m/s^2: stops in 7.1 m) is free
    cfg = P2DBMConfig(samples=1, plan_steps=8, learned_modes=False, proposals=True, others="constant_velocity",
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
    assert bool(judge5.reward(prev, nxt, vmask, 0, None)[1])
    # side by side in two lanes, facing -x across the +-pi seam: apart all along (turned the
    # long way round, a quarter of the way the boxes would stand across the lanes and touch)
    far, near = state(-5.0, 0.0, yaw=3.1, other_x=-5.0, other_y=2.2), state(-8.0, 0.0, yaw=-3.1, other_x=-8.0, other_y=2.2)
    assert not vehicle_hits_between(far, near, vmask, s, RewardConfig(veh_substeps=5))
    long_way = far + 0.25 * (near - far)
    assert judge.collided(long_way, long_way, vmask, 0)
    with pytest.raises(ValueError, match="veh_substeps"):
        RewardConfig(veh_substeps=0)


@pytest.mark.parametrize("cv_steps, moved_m", [(0, 8 * 2.5), (2, 2 * 2.5)])
def test_constant_velocity_samples_hold_the_others_speed_for_cv_steps(cv_steps, moved_m):
    """The stub's other car never moves; in the extra constant-velocity sample it keeps its
    5 m/s for cv_steps steps (all T steps with 0), then reacts (here: stands) again."""
    scene = road_scene()
    scene.vehicles[1, 3] = 5.0
    model = StubModel([(5.0, 0.0, 0.0, 0.0)] * 8)
    cfg = P2DBMConfig(samples=2, cv_samples=1, cv_steps=cv_steps, plan_steps=8)
    fc = p2dbm.forecast(model, scene)
    cand = p2dbm.propose(fc, scene, cfg, FC.scale_m, FC.step_s, torch.Generator().manual_seed(0))
    states = p2dbm.simulate(model, fc, cand, cfg.plan_steps, cfg.others, FC.step_s, cfg=cfg)
    x = states[-1, :, 1, 0] * FC.scale_m - 30.0  # [B] how far the other car went
    assert torch.allclose(x[cand.cv], torch.tensor(moved_m), atol=1e-4)
    assert torch.allclose(x[~cand.cv], torch.tensor(0.0), atol=1e-4)


@pytest.mark.parametrize("accel, moved_m", [(2.0, 5.0 * 2 + 0.5 * 2.0 * 4), (-5.0, 5.0 * 5.0 / (2 * 5.0)), (10.0, 8 * 2.5 + 2.5)])
def test_constant_acceleration_samples_keep_the_measured_acceleration(accel, moved_m):
    """cv_accel: in the extra sample the other car (5 m/s, limit 13.9 m/s) keeps its measured
    acceleration for cv_steps = 4 steps (2 s), its speed within [0, limit], then reacts (stands):
    +2 m/s^2 goes 14 m; -5 m/s^2 stops after 2.5 m; +10 m/s^2 reaches the limit after
    0.89 s and goes 5 * 0.89 + 5 * 0.89^2 + 13.9 * 1.11 m."""
    scene = road_scene()
    scene.vehicles[1, 3] = 5.0
    if accel == 10.0:
        tc = (13.9 - 5.0) / 10.0
        moved_m = 5.0 * tc + 0.5 * 10.0 * tc * tc + 13.9 * (2.0 - tc)
    model = StubModel([(5.0, 0.0, 0.0, 0.0)] * 8)
    cfg = P2DBMConfig(samples=2, cv_samples=1, cv_steps=4, cv_accel=True, plan_steps=8)
    fc = p2dbm.forecast(model, scene)
    cand = p2dbm.propose(fc, scene, cfg, FC.scale_m, FC.step_s, torch.Generator().manual_seed(0))
    cand.accel = torch.tensor([0.0, accel]) / FC.scale_m
    states = p2dbm.simulate(model, fc, cand, cfg.plan_steps, cfg.others, FC.step_s, cfg=cfg)
    x = states[-1, :, 1, 0] * FC.scale_m - 30.0
    assert torch.allclose(x[cand.cv], torch.tensor(moved_m), atol=1e-3)
    assert torch.allclose(x[~cand.cv], torch.tensor(0.0), atol=1e-4)


def test_speed_history_measures_the_acceleration_by_vehicle_id():
    """Vehicle 7 speeds up by 0.2 m/s per 0.1 s tick (2 m/s^2) and vehicle 9 appears late: the
    change over the last 0.5 s is 2 m/s^2 for 7, 0 for 9 (seen once) and for an unknown id; a new
    episode (time going back) starts over."""
    hist = p2dbm.SpeedHistory()
    for k in range(10):
        s = road_scene()
        s.t_s, s.seq = 0.1 * k, k
        s.vehicle_ids[1], s.vehicles[1, 3] = 7, 1.0 + 0.2 * k
        if k == 9:
            s.vehicles[2], s.vehicles_mask[2], s.vehicle_ids[2] = s.vehicles[1], True, 9
        hist.add(s)
    a = hist.accel(0.9, np.array([7, 9, 3]))
    assert np.allclose(a, [2.0, 0.0, 0.0], atol=1e-4)
    assert np.allclose(hist.accel(0.8, np.array([7])), 0.0)  # only for the newest scene
    s = road_scene()
    s.vehicle_ids[1] = 7
    hist.add(s)  # t = 0 again: a new episode
    assert np.allclose(hist.accel(0.0, np.array([7])), 0.0)


@pytest.mark.parametrize("stop_mps2", [0.0, 3.0])
def test_lane_keeping_stands_before_a_junction_the_route_leaves_it_for(stop_mps2):
    """The route changes to the left lane at once; the ego's own lane goes on through a
    junction from x = 40 m (its last lane point before it: 36 m). With keep_lane_stop_mps2
    the lane-keeping proposals stand 5 m before that point; without, they drive on at speed."""
    scene = road_scene()
    scene.vehicles_mask[1] = False  # no car ahead
    scene.road[:40][scene.road[:40, 0] >= 40.0, 4] = 1.0  # the right lane's points from 40 m: a junction
    scene.route[:, 1] = np.where(scene.route[:, 0] >= 8.0, 3.5, scene.route[:, 0] / 8.0 * 3.5)
    cfg = P2DBMConfig(samples=1, plan_steps=8, learned_modes=False, proposals=True, accels_mps2=(0.0,),
                      keep_lane_accels_mps2=(0.0, 2.0), keep_lane_stop_mps2=stop_mps2)
    fc = p2dbm.forecast(StubModel([(0.0, 0.0, 0.0, 0.0)]), scene)
    cand = p2dbm.propose(fc, scene, cfg, FC.scale_m, FC.step_s, torch.Generator().manual_seed(0))
    keep = cand.plans[1:]  # [the route proposal, then the two lane-keeping ones]
    assert len(keep) == 2 and np.allclose(keep[:, :, 1], 0.0, atol=1e-6)  # in the ego's lane
    if stop_mps2:
        # braking at 3 m/s^2 from 10 m/s to stand at 31 m: 2 m/s left after 4 s, short of 31 m
        assert np.all(keep[:, -1, 3] < 2.5) and np.all(keep[:, -1, 0] <= 36.0 - 5.0)
        assert np.all(np.diff(keep[:, 3:, 3], axis=1) < 0)  # both brake from their 4th point on
    else:
        assert np.all(keep[:, -1, 0] >= 39.0)


def test_worst_weight_prefers_the_candidate_that_is_safe_in_every_draw():
    """Candidate 0 is fast in three draws and collides in the fourth, candidate 1 is slower and
    free in all four: the paper's mean picks 0, the worst-sample blend picks 1."""
    returns = torch.tensor([6.0, 6.0, 6.0, -5.0, 2.5, 2.5, 2.5, 2.5])  # means 3.25 and 2.5
    best, values = p2dbm.select(returns, 4)
    assert best == 0 and values.tolist() == [3.25, 2.5]
    best, values = p2dbm.select(returns, 4, worst_weight=0.5)
    assert best == 1 and values.tolist() == [-0.875, 2.5]
    with pytest.raises(ValueError, match="worst_weight"):
        P2DBMConfig(worst_weight=1.5)


def test_lane_keeping_loses_value_as_it_uses_up_the_stretch_before_the_junction():
    """keep_lane_deadline: the route changes to the left lane at once and the ego's own lane goes
    through a junction from x = 40 m (the trace ends at 36 m). Keeping 10 m/s for 4 s ends past
    the junction (the full weight); braking at 7 m/s^2 stands after 7.1 m, 28.9 m short of the
    trace's end, of the 30 m stretch (a 4 % share); the route proposal pays nothing."""
    scene = road_scene()
    scene.vehicles_mask[1] = False
    scene.road[:40][scene.road[:40, 0] >= 40.0, 4] = 1.0
    scene.route[:, 1] = np.where(scene.route[:, 0] >= 8.0, 3.5, scene.route[:, 0] / 8.0 * 3.5)
    base = dict(samples=1, plan_steps=8, learned_modes=False, proposals=True, accels_mps2=(0.0,),
                keep_lane_accels_mps2=(-7.0, 0.0))
    fc = p2dbm.forecast(StubModel([(0.0, 0.0, 0.0, 0.0)]), scene)
    cand = p2dbm.propose(fc, scene, P2DBMConfig(**base, keep_lane_deadline=4.0), FC.scale_m, FC.step_s,
                         torch.Generator().manual_seed(0))
    travelled = float(np.hypot(*cand.plans[1, 7, :2]))  # braking: stands on the lane (a straight line)
    assert 6.5 < travelled < 7.5
    assert np.allclose(cand.offset, [0.0, -4.0 * (1.0 - (36.0 - travelled) / 30.0), -4.0], atol=0.05)
    off = p2dbm.propose(fc, scene, P2DBMConfig(**base), FC.scale_m, FC.step_s, torch.Generator().manual_seed(0))
    assert off.offset is None  # off: no offsets


def test_the_follow_proposal_stops_behind_the_standing_car_and_beats_braking_at_once():
    """The car 30 m ahead stands: keeping 10 m/s hits it, braking at 7 m/s^2 stands 23 m short
    of it; the follow profile keeps speed and brakes at 3 m/s^2 to stand 2 m behind it: free,
    and faster for longer, so it is chosen."""
    model = StubModel([(0.0, 0.0, 0.0, 0.0)])
    cfg = P2DBMConfig(samples=1, plan_steps=8, learned_modes=False, proposals=True, others="constant_velocity",
                      accels_mps2=(-7.0, 0.0), follow_accels_mps2=(0.0,))
    best, values = search(model, cfg)
    assert len(values) == 3 and best == 2, values
    assert values[1] < values[2] - 10  # keeping speed pays the collision


def test_follow_lanes_and_align_add_their_candidates_where_the_route_changes_lanes():
    """The route lies in the left lane (3.5 m); a car drives beside the ego there, 2 m ahead,
    at 8 m/s, the stopped car stays 30 m ahead in the ego's lane. Where the route leaves the
    ego's lane: the route profiles and their follow variants, the lane-keeping profiles and
    theirs (follow_lanes), the next lane's (here the route's lane) and theirs, and the aligning
    ones (follow_align) along the own lane behind the car beside, which fall back behind it."""
    scene = road_scene()
    scene.route[:, 1] = 3.5
    scene.vehicles[2] = (2.0, 3.5, 0.0, 8.0, 4.5, 1.8, 13.9)
    scene.vehicles_mask[2], scene.vehicle_ids[2] = True, 2
    model = StubModel([(0.0, 0.0, 0.0, 0.0)])
    fc = p2dbm.forecast(model, scene)
    gen = torch.Generator().manual_seed(0)
    cfg = P2DBMConfig(samples=1, plan_steps=8, learned_modes=False, proposals=True, accels_mps2=(-7.0, 0.0),
                      keep_lane_accels_mps2=(0.0,), next_lane_accels_mps2=(0.0,), follow_accels_mps2=(3.0,),
                      follow_lanes=True, follow_align=True, follow_align_accels_mps2=(0.0, 1.5), follow_headway_s=1.0)
    cand = p2dbm.propose(fc, scene, cfg, FC.scale_m, FC.step_s, gen)
    # route 2 + follow 1, keep 1 + keep-follow 1, next 1 + next-follow 1, align 2
    assert cand.plans.shape[0] == 9
    align = cand.plans[-2:]
    assert np.all(np.abs(align[:, :, 1]) < 0.3)  # they hold the ego's lane
    beside_rear = 2.0 - 2.25 + 8.0 * 0.5 * np.arange(1, cand.plans.shape[1] + 1)
    assert np.all(align[:, -1, 0] + 2.25 <= beside_rear[-1])  # and end behind the car beside
    assert np.all(align[:, -1, 0] < cand.plans[3, -1, 0] - 5.0)  # falling back where lane keeping at 0 m/s^2 holds on
    no_headway = p2dbm.propose(fc, scene, replace(cfg, follow_headway_s=0.0), FC.scale_m, FC.step_s, gen).plans[-2:]
    assert np.all(align[:, -1, 0] < no_headway[:, -1, 0] - 2.0)  # the headway keeps them farther back
    plain = p2dbm.propose(fc, scene, P2DBMConfig(samples=1, plan_steps=8, learned_modes=False, proposals=True,
                                                 accels_mps2=(-7.0, 0.0), keep_lane_accels_mps2=(0.0,),
                                                 next_lane_accels_mps2=(0.0,)), FC.scale_m, FC.step_s, gen)
    assert plain.plans.shape[0] == 4  # route 2, keep 1, next 1: the follow switches are off by default
