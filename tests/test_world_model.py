import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from planner_service.geometry import boxes_overlap as np_overlap  # noqa: E402
from planner_service.world_model import RewardConfig, advance, boxes_overlap, lane_deviation_m, step_reward  # noqa: E402


def test_torch_and_numpy_box_tests_agree():
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.uniform(-6, 6, (500, 2)), rng.uniform(-3, 3, (500, 1)), rng.uniform(1, 5, (500, 2))], 1)
    b = np.concatenate([rng.uniform(-6, 6, (500, 2)), rng.uniform(-3, 3, (500, 1)), rng.uniform(1, 5, (500, 2))], 1)
    t = boxes_overlap(torch.tensor(a), torch.tensor(b)).numpy()
    assert (t == np_overlap(a, b)).all() and 0 < t.mean() < 1


def test_advance_moves_in_the_vehicle_frame():
    veh = torch.zeros(1, 2, 7)
    veh[0, 1, :3] = torch.tensor([1.0, 0.0, math.pi / 2])  # facing +y
    delta = torch.tensor([[[0.1, 0.0, 0.0, 0.02], [0.1, 0.0, 0.1, 0.0]]])
    out = advance(veh, delta)
    assert torch.allclose(out[0, 0, :4], torch.tensor([0.1, 0.0, 0.0, 0.02]))
    assert torch.allclose(out[0, 1, :3], torch.tensor([1.0, 0.1, math.pi / 2 + 0.1]), atol=1e-6)


def test_lane_deviation_and_rewards():
    route = torch.tensor([[float(x), 0.0] for x in range(0, 40, 2)])
    ego = torch.tensor([[5.0, 1.0], [5.0, -0.5]])
    assert torch.allclose(lane_deviation_m(ego, route), torch.tensor([1.0, -0.5]), atol=1e-5)
    scale = 50.0
    veh = torch.zeros(2, 2, 7)
    veh[:, :, 4], veh[:, :, 5], veh[:, :, 6] = 4.5 / scale, 1.8 / scale, 20.0 / scale
    veh[:, 0, 3] = 20.0 / scale  # at the limit
    veh[0, 1, 0] = 3.0 / scale  # overlapping the ego
    veh[1, 1, 0] = 30.0 / scale  # far ahead
    r, coll, terms = step_reward(veh, torch.ones(2, 2, dtype=torch.bool), route, scale, RewardConfig())
    assert coll.tolist() == [True, False]
    assert torch.allclose(terms["speed"], torch.ones(2))
    assert torch.allclose(r, torch.full((2,), 1.0 + 0.1 * 1.0))


def test_offroad_distance():
    from planner_service.world_model import offroad_m

    road = torch.tensor([[float(x), 0.0, 0.0, 3.5] for x in range(0, 40, 4)])
    ego = torch.tensor([[10.0, 1.0], [10.0, 3.0], [10.0, -6.0]])
    out = offroad_m(ego, road)
    assert out[0] < 0 and abs(out[1] - 1.25) < 1e-5 and abs(out[2] - 4.25) < 1e-5


def test_limit_from_road_reads_the_lane_the_rolled_out_ego_is_on():
    """A 20 m/s lane (x < 40 m) runs into a 10 m/s zone: an ego at 20 m/s in the zone is at
    the limit by the t = 0 attribute, and twice the limit by the road's."""
    from planner_service.world_model import offroad_m

    route = torch.tensor([[float(x), 0.0] for x in range(0, 80, 2)])
    road = torch.tensor([[float(x), 0.0, 0.0, 3.5, 20.0 if x < 40 else 10.0] for x in range(0, 80, 4)])
    scale = 50.0
    veh = torch.zeros(2, 1, 7)
    veh[:, 0, 4], veh[:, 0, 5], veh[:, 0, 6] = 4.5 / scale, 1.8 / scale, 20.0 / scale
    veh[:, 0, 3] = 20.0 / scale
    veh[0, 0, 0], veh[1, 0, 0] = 20.0 / scale, 60.0 / scale  # before and in the zone
    mask = torch.ones(2, 1, dtype=torch.bool)
    _, _, paper = step_reward(veh, mask, route, scale, RewardConfig(), road)
    _, coll, ours = step_reward(veh, mask, route, scale, RewardConfig(limit_from_road=True), road)
    assert torch.allclose(paper["speed"], torch.ones(2))
    assert torch.allclose(ours["speed"], torch.tensor([1.0, 0.0]))  # 1 - |20 - 10| / 10
    assert not coll.any() and (offroad_m(veh[:, 0, :2] * scale, road) < 0).all()  # the fifth column is not a width


def test_lane_gap_counts_a_cut_in_as_sumo_does_and_a_crossing_car_not():
    """SUMO's collision of lane_drop_zipper seed 165: the ego cuts in at 16 degrees, its front-
    bumper centre just over the lane line, the car whose nose is beside its rear 0.5 m away
    sideways. The boxes do not touch; SUMO's lane gap (the ego placed on the lane by its front)
    is negative. The same with the ego's front still 0.2 m short of the line, or a car that
    crosses the ego's path at a right angle, is no lane-gap hit."""
    from planner_service.world_model import Judge, lane_gap_hits, lane_half_widths, vehicle_hits

    def m(other_x, other_y, rel_yaw_deg):
        return torch.tensor([[[0.0, 0.0, 0.0, 7.3, 4.5, 1.8],
                              [other_x, other_y, math.radians(rel_yaw_deg), 0.5, 4.5, 1.8]]])

    half, vmask = torch.tensor([1.75, 1.75]), torch.ones(1, 2, dtype=torch.bool)
    crash = m(-2.98, 3.19, -15.7)
    assert not vehicle_hits(crash, vmask, RewardConfig()) and not vehicle_hits(crash, vmask, RewardConfig(), half)
    assert lane_gap_hits(crash, half).item() and vehicle_hits(crash, vmask, RewardConfig(lane_gap=True), half)
    assert not lane_gap_hits(m(-2.98, 3.39, -15.7), half).item()  # the front 0.2 m short of the line
    assert not lane_gap_hits(m(-2.98, 3.19, -15.7), torch.tensor([1.6, 1.6])).item()  # a 3.2 m lane
    assert not lane_gap_hits(m(1.0, 3.0, -90.0), half).item()  # crossing ahead of the ego
    assert not lane_gap_hits(m(-8.0, 3.19, -15.7), half).item()  # its nose behind the ego's length
    # the judge reads each vehicle's lane width at the road point nearest it at t = 0
    s = 10.0
    start = torch.tensor([[[0.0, 0.0, 0.0, 0.73, 0.45, 0.18, 1.39], [-0.3, 0.33, 0.0, 0.05, 0.45, 0.18, 1.39]]])
    end = start.clone()
    end[0, 1, :3] = torch.tensor([-0.298, 0.319, math.radians(-15.7)])  # the crash above, scaled
    for lane_m, hit in ((3.5, True), (3.2, False)):
        road = torch.tensor([[0.0, 0.0, 0.0, 3.5, 13.9], [-3.0, 3.3, 0.0, lane_m, 13.9]])
        assert lane_half_widths(start[0], road, s).tolist() == pytest.approx([1.75, lane_m / 2])
        judge = Judge(torch.zeros(0, 2), road, None, s, 0.5, RewardConfig(lane_gap=True, offroad_margin_m=99.0))
        assert bool(judge.collided(start, end, vmask, 0)) == hit
        assert not Judge(torch.zeros(0, 2), road, None, s, 0.5, RewardConfig(offroad_margin_m=99.0)).collided(start, end, vmask, 0)
