"""Drivers beside the ego keep their speed until the ego is in their lane (neighbours.py)."""
import math

import torch

from planner_service.planners.neighbours import beside_not_in_lane, hold_neighbours


def _veh(rows):
    """rows of (x_m, y_m, yaw, speed_mps) -> veh [1, A, 7] at scale 1 (4.5 x 1.8 m cars)."""
    return torch.tensor([[[x, y, yaw, v, 4.5, 1.8, 13.9] for x, y, yaw, v in rows]])


def test_only_parallel_cars_beside_or_behind_the_ego_in_the_next_lane_are_held():
    veh = _veh([(0, 0, 0, 10),           # the ego
                (-1, -3.5, 0, 9),        # alongside in the next lane: held
                (-12, 3.5, 0, 12),       # behind in the next lane: held
                (-1, -1.0, 0, 9),        # already in the ego's lane: reacts
                (10, -3.5, 0, 9),        # ahead of the ego: reacts (leaders do not yield anyway)
                (5, -3.5, math.pi / 2, 5),  # crossing: reacts
                (-1, -8.0, 0, 9)])       # two lanes away: reacts
    mask = torch.ones(1, 7, dtype=torch.bool)
    assert beside_not_in_lane(veh, mask, 1.0).tolist() == [[False, True, True, False, False, False, False]]
    delta = torch.full((1, 7, 4), -1.0)  # a braking forecast for everybody
    out = hold_neighbours(veh, delta, mask, 1.0, 0.5)  # scale 1: speeds in m/s, 0.5 s
    assert torch.allclose(out[0, 1], torch.tensor([4.5, 0, 0, 0])) and torch.allclose(out[0, 2], torch.tensor([6.0, 0, 0, 0]))
    assert torch.equal(out[0, [0, 3, 4, 5, 6]], delta[0, [0, 3, 4, 5, 6]])
    mask[0, 1] = False  # padding is never held
    assert not beside_not_in_lane(veh, mask, 1.0)[0, 1]
