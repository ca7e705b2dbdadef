"""The optimised forward pass against the paper's formula computed pair by pair
(planner_service.model.naive), on synthetic scenes and on recorded SUMO scenes; the planner's
per-step entry point against the full forward; the search's decision against the naive search."""
from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fixtures.scenes import make_episode, recorded_scenes
from planner_service import planners
from planner_service.model import checkpoint as ckpt
from planner_service.model.config import preset
from planner_service.model.features import featurize, to_tensors
from planner_service.model.naive import NaiveModel, naive_forward
from planner_service.model.network import P2DBM
from planner_service.planners.p2dbm import DEFAULT_CHECKPOINT

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def recorded():
    return recorded_scenes()


@pytest.fixture(scope="module")
def shipped():
    return ckpt.load(DEFAULT_CHECKPOINT)[0]


def _close(fast, ref, atol=2e-5):
    assert ref.mean.abs().max() > 1e-2  # not trivially equal
    torch.testing.assert_close(fast.mean, ref.mean, atol=atol, rtol=0)
    torch.testing.assert_close(fast.logits, ref.logits, atol=atol, rtol=0)


def test_recorded_scenes_are_dense(recorded):
    assert len(recorded["suite"]) == 8 and min(s.num_vehicles for s in recorded["suite"]) >= 18
    assert len(recorded["wide"]) == 8 and min(s.num_vehicles for s in recorded["wide"]) >= 30


@pytest.mark.parametrize("route_in_encoder", [False, True])
def test_forward_equals_the_naive_formula_on_synthetic_scenes(route_in_encoder):
    p = preset("cpu")
    torch.manual_seed(3)
    model = P2DBM(dataclasses.replace(p.model, route_in_encoder=route_in_encoder), p.features).eval()
    b = to_tensors(featurize(make_episode(7, n_scenes=3, n_vehicles=9, n_lanes=3)))  # 3 scenes, 3 contexts
    with torch.no_grad():
        _close(model(b), naive_forward(model, b))


def test_forward_equals_the_naive_formula_on_recorded_scenes(recorded, shipped):
    scenes = [recorded["wide"][0], recorded["suite"][3]]
    for s in scenes:
        f = to_tensors(featurize([s], shipped.fc))
        with torch.no_grad():
            _close(shipped(f), naive_forward(shipped, f))


def test_paper_preset_forward_equals_the_naive_formula(recorded):
    p = preset("paper")
    torch.manual_seed(0)
    model = P2DBM(p.model, p.features).eval()
    f = to_tensors(featurize([recorded["suite"][0]], p.features))
    with torch.no_grad():
        _close(model(f), naive_forward(model, f), atol=5e-5)


def _moved_rollouts(scene, model: P2DBM, B: int, seed: int):
    """B rollouts of one scene, every vehicle moved a little, a random mode each:
    (features, veh [B, A, 7], vmask [B, A], z [B, A])."""
    f = to_tensors(featurize([scene], model.fc))
    A = f["veh"].shape[1]
    g = torch.Generator().manual_seed(seed)
    veh = f["veh"].expand(B, -1, -1).clone()
    veh[..., :3] += 0.05 * torch.randn(B, A, 3, generator=g)
    return f, veh, f["veh_mask"].expand(B, -1), torch.randint(0, model.cfg.modes, (B, A), generator=g)


def test_rollout_step_is_the_first_step_of_the_sampled_mode(recorded, shipped):
    """B rollouts of one scene with moved vehicles and random modes: rollout_step equals the
    full forward's mean[b, a, z[b, a], 0] and the naive formula's."""
    f, veh, vmask, z = _moved_rollouts(recorded["wide"][2], shipped, 6, 4)
    B, A = z.shape
    with torch.inference_mode():
        ctx = shipped.encode_context(f)
        got = shipped.rollout_step(veh, vmask, ctx, z)
        full = shipped(dict(f, veh=veh, veh_mask=vmask), context=ctx).mean
        naive = NaiveModel(shipped)
        ref = naive.rollout_step(veh, vmask, naive.encode_context(f), z)
    bi, ai = torch.arange(B)[:, None], torch.arange(A)[None]
    assert got.shape == (B, A, 4) and ref.abs().max() > 1e-3
    torch.testing.assert_close(got, full[bi, ai, z, 0], atol=1e-6, rtol=0)
    torch.testing.assert_close(got, ref, atol=2e-5, rtol=0)


def test_an_ego_adapter_changes_the_ego_alone_in_every_pass(recorded, shipped):
    """The shipped model with a (random, non-zero) ego adapter: the full forward equals the naive
    formula, rollout_step equals the forward's first step (all vehicles, and the others only),
    and every other vehicle's forecast is the model's without the adapter."""
    cfg = dataclasses.replace(shipped.cfg, ego_adapter=8)
    model = P2DBM(cfg, shipped.fc)
    missing, _ = model.load_state_dict(shipped.state_dict(), strict=False)
    assert missing and all(k.startswith("ego_adapter.") for k in missing)
    torch.manual_seed(5)
    for ad in model.ego_adapter:
        torch.nn.init.normal_(ad.net[3].weight, 0.0, 0.5)
    model.eval()
    f, veh, vmask, z = _moved_rollouts(recorded["wide"][2], model, 4, 6)
    B, A = z.shape
    with torch.inference_mode():
        _close(model(f), naive_forward(model, f))
        ctx = model.encode_context(f)
        full = model(dict(f, veh=veh, veh_mask=vmask), context=ctx).mean
        plain = shipped(dict(f, veh=veh, veh_mask=vmask), context=shipped.encode_context(f)).mean
        got, others = model.rollout_step(veh, vmask, ctx, z), model.rollout_step(veh, vmask, ctx, z, torch.arange(1, A))
    bi, ai = torch.arange(B)[:, None], torch.arange(A)[None]
    assert (full[:, 0] - plain[:, 0]).abs().max() > 1e-2  # the adapter moved the ego's modes
    torch.testing.assert_close(full[:, 1:], plain[:, 1:], atol=1e-6, rtol=0)
    torch.testing.assert_close(got, full[bi, ai, z, 0], atol=1e-6, rtol=0)
    torch.testing.assert_close(others, got[:, 1:], atol=1e-6, rtol=0)


def test_rollout_step_refuses_training_mode(shipped):
    shipped.train()
    try:
        with pytest.raises(ValueError, match="eval mode"):
            shipped.rollout_step(torch.zeros(1, 1, 7), torch.ones(1, 1, dtype=torch.bool), None, torch.zeros(1, 1, dtype=torch.long))
    finally:
        shipped.eval()


def test_search_chooses_the_same_ego_mode_as_the_naive_search(recorded):
    """The exact configuration: the planner's search with the optimised model and with the
    naive formula, same seed, on recorded dense scenes: the same chosen mode, equal values."""
    pl = planners.make("p2dbm", samples=2, plan_steps=4)
    fast_model = pl.model
    for s in recorded["suite"][:4:2] + recorded["wide"][:1]:
        pl.model = fast_model
        pl.reset("r", 11)
        k_fast, v_fast, _ = pl.search(s)
        pl.model = NaiveModel(fast_model)
        pl.reset("r", 11)
        k_naive, v_naive, _ = pl.search(s)
        assert k_fast == k_naive
        np.testing.assert_allclose(v_fast, v_naive, atol=1e-3, rtol=0)
        assert np.ptp(v_fast) > 1e-3  # the modes are told apart


def test_bench_refuses_more_vehicles_than_recorded():
    r = subprocess.run([sys.executable, "-m", "p2dbm_cli", "bench", "planner", "--preset", "cpu", "--vehicles", "99"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "--vehicles 99" in r.stderr


def test_merged_weights_are_cached_only_while_the_parameters_stand(recorded):
    """The gradient-free passes reuse the attention's merged weights (the fold of W_q, W_k W_2,
    W_o, W_v W_2 and the stacked key/value projection); an in-place change of a parameter (an
    optimiser step, load_state_dict) rebuilds them: the output is that of a fresh copy of the
    changed model, bit for bit, and differs from before."""
    import copy

    p = preset("cpu")
    torch.manual_seed(0)
    model = P2DBM(p.model, p.features).eval()
    f = to_tensors(featurize([recorded["suite"][0]], model.fc))
    with torch.inference_mode():
        before = model(f).mean
        assert torch.equal(model(f).mean, before)  # from the cache
    with torch.no_grad():
        model.dec_attn[0].wk.weight.add_(0.05)  # in place: the version counter moves
        model.rel_w2.bias.add_(0.05)  # shared by every layer's fold
    fresh = copy.deepcopy(model)
    for m in fresh.modules():  # a copy that never cached anything
        if hasattr(m, "_weight_cache"):
            m._weight_cache = {}
    with torch.inference_mode():
        after, ref = model(f).mean, fresh(f).mean
    assert not torch.allclose(after, before)
    assert torch.equal(after, ref)
    with torch.enable_grad():  # training builds them anew and keeps the gradient path
        model.train()
        out = model(f).mean.sum()
        out.backward()
    assert model.dec_attn[0].wq.weight.grad is not None and model.rel_w2.weight.grad is not None
