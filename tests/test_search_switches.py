"""The p2dbm search's speed and approximation switches (P2DBMConfig) against the exact search on
recorded dense SUMO scenes (benchmarks/data/dense_scenes.msgpack): `rollout_chunk` (exact)
gives the same decision and values, and so does decoding only the vehicles whose steps are read
(exact); `reactive_radius_m`, `reach_margin_m` and `freeze_far` (approximations) choose the
exact search's ego mode on at least 95 % of the scenes."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fixtures.scenes import recorded_scenes
from planner_service import planners

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def scenes():
    sets = recorded_scenes()
    return sets["suite"] + sets["wide"]


def _decisions(planner, scenes, seed=5):
    out = []
    for s in scenes:
        planner.reset("switch", seed)
        k, values, _ = planner.search(s)
        out.append((k, values))
    return out


def test_chunked_search_equals_one_batch(scenes):
    """Chunks of 5 rollouts (not a divisor of the 16) on 2 threads: the same chosen mode and
    values as one batch, and torch's thread setting is restored."""
    kw = dict(samples=2, plan_steps=4)
    exact = _decisions(planners.make("p2dbm", **kw), scenes[::3])
    threads = torch.get_num_threads()
    chunked = _decisions(planners.make("p2dbm", rollout_chunk=5, rollout_threads=2, **kw), scenes[::3])
    assert torch.get_num_threads() == threads
    for (k0, v0), (k1, v1) in zip(exact, chunked):
        assert k0 == k1
        np.testing.assert_allclose(v1, v0, atol=1e-5, rtol=0)
        assert np.ptp(v0) > 1e-3  # the modes are told apart


def test_reactive_radius_chooses_the_exact_mode_on_95_percent_of_recorded_scenes(scenes):
    """reactive_radius_m = 60: vehicles beyond 60 m of the ego replay their forecast. On the
    `wide` recorded scenes (30+ vehicles within 120 m; in the suite's own scenes every vehicle
    is within 50 m, where the switch changes nothing), two seeds each (K 8, N 4, T 8): the
    chosen ego mode is the exact search's on >= 95 % of the 16 searches."""
    wide = scenes[8:]
    kw = dict(samples=4, plan_steps=8, rollout_chunk=16)
    exact, approx = planners.make("p2dbm", **kw), planners.make("p2dbm", reactive_radius_m=60.0, **kw)
    pairs = [(a, b) for seed in (5, 6) for a, b in zip(_decisions(exact, wide, seed), _decisions(approx, wide, seed))]
    agree = np.mean([a[0] == b[0] for a, b in pairs])
    assert agree >= 0.95, f"same ego mode on {100 * agree:.0f} % of {len(pairs)} searches"
    assert max(np.abs(a[1] - b[1]).max() for a, b in pairs) > 0  # the switch did change the rollouts


def test_decoding_only_what_is_read_is_exact(scenes):
    """rollout_step(decode=...) returns the rows of the full pass for the vehicles asked for,
    bit for bit (their decoder reads every vehicle's encoding, no other vehicle's decoder)."""
    from planner_service.model.features import featurize, to_tensors

    model = planners.make("p2dbm").model
    with torch.inference_mode():
        f = to_tensors(featurize([scenes[8]], model.fc))
        ctx = model.encode_context(f)
        B, A = 6, f["veh"].shape[1]
        veh = f["veh"].expand(B, -1, -1).clone()
        veh[..., :2] += 0.02 * torch.randn(B, A, 2, generator=torch.Generator().manual_seed(1))
        z = torch.randint(0, model.cfg.modes, (B, A), generator=torch.Generator().manual_seed(0))
        full = model.rollout_step(veh, f["veh_mask"].expand(B, -1), ctx, z)
        for idx in ([0, 3, 7], [1, 2, A - 1]):
            d = torch.tensor(idx)
            sub = model.rollout_step(veh, f["veh_mask"].expand(B, -1), ctx, z, decode=d)
            assert sub.shape == (B, len(idx), 4)
            assert torch.equal(sub, full[:, d])


def test_reach_margin_chooses_the_exact_candidate_on_95_percent_of_recorded_scenes(scenes):
    """reach_margin_m = 10: vehicles whose t = 0 forecast never comes within 10 m of any ego
    plan replay it instead of reacting. On all 16 recorded scenes (the suite's and the wide
    ones), for the proposals of `p2dbm_route` and the learned modes of `p2dbm` (N 4, T 8): the
    chosen candidate is the exact search's on >= 95 % of the 32 searches, and fewer vehicles
    react."""
    from planner_service.planners.search import rollout as search

    reacting = []
    real = search.reactive

    def counted(*a, **k):
        r = real(*a, **k)
        reacting.append((int(r.sum()), r.numel()))
        return r

    pairs = []
    for name in ("p2dbm_route", "p2dbm"):
        exact = _decisions(planners.make(name, samples=4), scenes)
        search.reactive = counted
        try:
            approx = _decisions(planners.make(name, samples=4, reach_margin_m=10.0), scenes)
        finally:
            search.reactive = real
        pairs += list(zip(exact, approx))
    agree = np.mean([a[0] == b[0] for a, b in pairs])
    assert agree >= 0.95, f"same candidate on {100 * agree:.0f} % of {len(pairs)} searches"
    assert sum(n for n, _ in reacting) < 0.7 * sum(a for _, a in reacting)  # the switch does skip vehicles


def test_frozen_keys_of_the_scene_itself_give_the_full_pass(scenes):
    """rollout_step(frozen=) on the planned scene itself, where the frozen t = 0 keys
    and values are the true ones: the queried vehicles' rows are the full pass's (up to float
    rounding: the slot lists are padded to fewer slots), with and without a decode subset."""
    from planner_service.model.features import featurize, to_tensors

    model = planners.make("p2dbm").model
    with torch.inference_mode():
        f = to_tensors(featurize([scenes[8]], model.fc))
        ctx = model.encode_context(f)
        B, A = 4, f["veh"].shape[1]
        veh, vmask = f["veh"].expand(B, -1, -1).clone(), f["veh_mask"].expand(B, -1)
        z = torch.randint(0, model.cfg.modes, (B, A), generator=torch.Generator().manual_seed(0))
        full = model.rollout_step(veh, vmask, ctx, z)
        q = torch.tensor([0, 2, 5, A - 1])
        frozen = model.frozen_states(f, ctx, q)
        sub = model.rollout_step(veh, vmask, ctx, z, frozen=frozen)
        torch.testing.assert_close(sub, full[:, q], atol=1e-5, rtol=0)
        d = torch.tensor([2, A - 1])
        torch.testing.assert_close(model.rollout_step(veh, vmask, ctx, z, d, frozen), full[:, d], atol=1e-5, rtol=0)
        moved = veh.clone()
        moved[:, 1:, :2] += 0.02  # the others moved: the frozen keys are no longer theirs
        assert not torch.allclose(model.rollout_step(moved, vmask, ctx, z, frozen=frozen),
                                  model.rollout_step(moved, vmask, ctx, z)[:, q], atol=1e-5)


def test_freeze_far_chooses_the_exact_candidate_on_95_percent_of_recorded_scenes(scenes):
    """freeze_far with reach_margin_m = 10: the vehicles that replay their forecast are not
    encoded again either (their t = 0 keys and values). On all 16 recorded scenes, for
    `p2dbm_route` and `p2dbm` (N 4, T 8): the chosen candidate is the exact search's on
    >= 95 % of the 32 searches, and fewer vehicles are encoded."""
    from planner_service.model import network

    encoded = []
    real = network.P2DBM._encode

    def counted(self, veh, slots, ctx, frozen=None, kv_out=None):
        if veh.shape[0] > 1:  # the rollouts' passes (the t = 0 pass has a batch of 1)
            encoded.append((veh.shape[1] if frozen is None else len(frozen.queries), veh.shape[1]))
        return real(self, veh, slots, ctx, frozen, kv_out)

    pairs = []
    for name in ("p2dbm_route", "p2dbm"):
        exact = _decisions(planners.make(name, samples=4), scenes)
        network.P2DBM._encode = counted
        try:
            approx = _decisions(planners.make(name, samples=4, reach_margin_m=10.0, freeze_far=True), scenes)
        finally:
            network.P2DBM._encode = real
        pairs += list(zip(exact, approx))
    agree = np.mean([a[0] == b[0] for a, b in pairs])
    assert agree >= 0.95, f"same candidate on {100 * agree:.0f} % of {len(pairs)} searches"
    assert sum(n for n, _ in encoded) < 0.7 * sum(a for _, a in encoded)  # the switch does skip vehicles


def test_switches_are_checked():
    from planner_service.planners.p2dbm import P2DBMConfig

    for bad in ({"rollout_chunk": -1}, {"rollout_threads": 0}, {"reactive_radius_m": -5.0}, {"reach_margin_m": -1.0},
                {"freeze_far": True}):
        with pytest.raises(ValueError):
            P2DBMConfig.of(**bad)


def test_flat_keys_reach_the_part_that_has_them_and_an_unknown_key_names_the_valid_ones():
    """--planner-kw keeps its flat keys: each goes to the search, its profiles, its rollout
    switches or the reward; an unknown key is one ValueError naming the valid keys."""
    from planner_service.planners.p2dbm import P2DBMConfig

    cfg = P2DBMConfig.of(rollout_chunk=16, reach_margin_m=10, samples=8, learned_modes=True, others="open_loop",
                         follow_accels_mps2="1.5,3", lane_gap=True, freeze_far=True)
    assert (cfg.rollout.rollout_chunk, cfg.rollout.reach_margin_m, cfg.rollout.freeze_far) == (16, 10, True)
    assert (cfg.samples, cfg.learned_modes, cfg.others) == (8, True, "open_loop")
    assert cfg.profiles.follow_accels_mps2 == (1.5, 3.0) and cfg.reward.lane_gap
    assert cfg.flat()["rollout_chunk"] == 16 and cfg.flat()["reward"]["lane_gap"] is True
    with pytest.raises(ValueError, match="unknown search planner option 'bogus'; valid: .*rollout_chunk"):
        planners.make("p2dbm", bogus=1)


def test_more_than_one_torch_thread_sets_a_passive_openmp_wait_policy():
    """set_torch_threads (every planner process, `p2dbm train`) makes idle OpenMP threads sleep,
    before torch loads, unless the variable is set; one thread leaves it alone."""
    import os
    import subprocess

    code = ("import os; from planner_service.planners import set_torch_threads as s; s({n}); "
            "print(os.environ.get('OMP_WAIT_POLICY', '-'))")
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    run = lambda n, e: subprocess.run([sys.executable, "-c", code.format(n=n)], capture_output=True, text=True,  # noqa: E731
                                      cwd=ROOT, env=e, check=True).stdout.strip()
    assert run(0, env) == "PASSIVE"  # torch's default: a thread per core (no torch import here)
    assert run(0, {**env, "OMP_WAIT_POLICY": "ACTIVE"}) == "ACTIVE"
    assert run(1, env) == "-"
