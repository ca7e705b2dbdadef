"""Reuse across replans (warm_plan, warm_modes) and successive halving (halve_after) against the
exact search on the 16 recorded dense SUMO scenes (benchmarks/data/dense_scenes.msgpack), for
`p2dbm`'s learned modes and `p2dbm_route`'s proposals (N 2, T 8): 32 searches each. A warm
search first replans on the scene 0.1 s earlier (fixtures.scenes.predecessor), then on the
scene with the seed's own draws. Measured agreements: docs/experiments/replan-speed-reuse.md."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from fixtures.scenes import predecessor, recorded_scenes
from planner_service import planners
from planner_service.planners.search.reuse import Halving, Warm, carry, shifted
from planner_service.planners.search.config import RolloutSwitches

pytestmark = pytest.mark.usefixtures("one_torch_thread")
NAMES = ("p2dbm", "p2dbm_route")
SEED = 5


@pytest.fixture(scope="module")
def scenes():
    sets = recorded_scenes()
    return sets["suite"] + sets["wide"]


@pytest.fixture(scope="module")
def exact(scenes):
    """name -> [(chosen candidate, values [C])] of the exact search on every scene (on one
    torch thread, as the tests: a module fixture runs before the function-scoped one)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return {name: _decisions(planners.make(name, samples=2), scenes) for name in NAMES}
    finally:
        torch.set_num_threads(n)


def _decisions(planner, scenes, warm: bool = False):
    out = []
    for s in scenes:
        planner.reset("reuse", SEED)
        if warm:
            planner.search(predecessor(s))
            planner._gen = torch.Generator().manual_seed(SEED)  # the scene's own draws, as the exact search's
        k, values, _ = planner.search(s)
        out.append((k, values))
    return out


def test_the_shifted_plan_is_the_previous_plan_from_now_in_the_current_frame():
    """A straight plan at 10 m/s from a replan 0.1 s ago, the ego 1 m on since then and turned
    by 0.1 rad: the shifted plan's points lie 1 m on along the old heading, in the new frame;
    a replan as old as its plan gives none."""
    from planner_service.wire import empty_scene

    plan = np.stack([10.0 * 0.5 * np.arange(1, 9), np.zeros(8), np.zeros(8), np.full(8, 10.0)], -1)
    warm = Warm(10, np.array([100.0, 50.0, 0.0, 10.0]), plan, np.array([7, 3]), np.zeros((2, 2), np.int64))
    s = empty_scene("x", 11)
    s.ego_world[:] = (101.0, 50.0, 0.1, 10.0)
    p = shifted(warm, s, 8, 0.5).plans[0]  # [8, 4]
    world_x = 100.0 + 1.0 + 5.0 * np.arange(1, 9)  # 0.1 s + k * 0.5 s at 10 m/s, past the plan's end too
    c, sn = np.cos(0.1), np.sin(0.1)
    np.testing.assert_allclose(p[:, 0], c * (world_x - 101.0), atol=1e-9)
    np.testing.assert_allclose(p[:, 1], -sn * (world_x - 101.0), atol=1e-9)
    np.testing.assert_allclose(p[:, 2], -0.1, atol=1e-9)
    s.seq = 18  # 0.8 s later: still within the 4 s plan
    assert shifted(warm, s, 8, 0.5) is not None
    s.seq = 50
    assert shifted(warm, s, 8, 0.5) is None


def test_carry_keeps_the_modes_of_the_vehicles_seen_before_by_id():
    warm = Warm(0, np.zeros(4), np.zeros((8, 4)), np.array([0, 11, 12, -1]), np.array([[5, 1, 2, 0], [6, 3, 4, 0]]))
    draws = torch.tensor([[7, 7, 7, 7], [7, 7, 7, 7]])
    out = carry(warm, np.array([0, 12, 13, 11]))(draws)  # 12 and 11 seen before, 13 is new, the ego not carried
    assert out.tolist() == [[7, 2, 7, 1], [7, 4, 7, 3]]


def test_a_dropped_candidate_is_never_chosen():
    """Halving.values: a candidate dropped at the cut scores below every kept one, even where
    the kept ones collided after the cut."""
    h = Halving(None, None, None, 2, 0.0, RolloutSwitches(halve_after=2, halve_margin=5.0))
    h.kept, h.partial = np.array([True, False, True]), np.array([1.0, -6.0, 0.5])
    v = h.values(np.array([-19.0, 0.0, -12.0]))
    assert int(np.argmax(v)) in (0, 2) and v[1] < min(v[0], v[2])


def test_warm_plan_keeps_the_exact_choice_among_the_exact_candidates(scenes, exact):
    """warm_plan adds the previous replan's plan as the last candidate; the others' values move
    by float rounding only (one more candidate in the batch), so among them the exact choice
    stands on >= 95 % of the 32 searches. Where the warm plan is chosen instead, it scored
    above the exact choice (measured: docs/experiments/replan-speed-reuse.md)."""
    same, warm_won, n = 0, 0, 0
    for name in NAMES:
        warm = _decisions(planners.make(name, samples=2, warm_plan=True), scenes, True)
        for (k0, v0), (k1, v1) in zip(exact[name], warm):
            n += 1
            assert len(v1) == len(v0) + 1  # the warm plan is one more candidate, last
            same += int(np.argmax(v1[:len(v0)]) == k0)
            if k1 == len(v0):
                warm_won += 1
                assert v1[-1] >= v1[k0]
            else:
                assert k1 == int(np.argmax(v1[:len(v0)]))
    assert same / n >= 0.95, f"the exact choice among the exact candidates on {same}/{n}"
    assert warm_won < n  # the warm plan does not win everywhere


def test_halving_chooses_the_exact_candidate_on_95_percent_of_recorded_scenes(scenes, exact, monkeypatch):
    """halve_after = 4, halve_margin = 5: after 4 of 8 steps the candidates more than 5 below
    the best partial value leave the batch. The chosen candidate is the exact search's on >= 95 %
    of the 32 searches, and candidates are dropped."""
    from planner_service.planners.search import reuse

    cuts: list = []
    real = reuse.Halving.__call__

    def counted(self, states):
        keep = real(self, states)
        cuts.append((int(self.kept.sum()), len(self.kept)))
        return keep

    monkeypatch.setattr(reuse.Halving, "__call__", counted)
    pairs = []
    for name in NAMES:
        approx = _decisions(planners.make(name, samples=2, halve_after=4, halve_margin=5.0), scenes)
        pairs += list(zip(exact[name], approx))
    agree = np.mean([a[0] == b[0] for a, b in pairs])
    assert agree >= 0.95, f"same candidate on {100 * agree:.0f} % of {len(pairs)} searches"
    assert sum(k for k, _ in cuts) < sum(c for _, c in cuts)  # the switch does drop candidates
