"""Model properties: frame invariance, permutation equivariance, padding, sizes, variants."""
from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from fixtures.scenes import make_episode
from planner_service.model.config import FeatureConfig, ModelConfig, preset
from planner_service.model.features import featurize, to_tensors
from planner_service.model.loss import loss
from planner_service.model.network import P2DBM, count_parameters

pytestmark = pytest.mark.usefixtures("one_torch_thread")


TINY = ModelConfig(dim=32, heads=4, enc_layers=2, dec_layers=2, modes=4, posterior_layers=1, dropout=0.0)


def tiny(variant: str = "multimodal", **kw) -> P2DBM:
    torch.manual_seed(0)
    cfg = dataclasses.replace(TINY, variant=variant, modes=TINY.modes if variant == "multimodal" else 1, **kw)
    return P2DBM(cfg).eval()


def scene_batch(seed: int = 3, n: int = 2) -> dict:
    return to_tensors(featurize(make_episode(seed, n_scenes=n, n_vehicles=8, n_lanes=3)))


def _rigid(batch: dict, dx: float, dy: float, th: float) -> dict:
    """Rotate by th then translate every pose of every block (x, y in units of 50 m)."""
    out = dict(batch)
    c, s = math.cos(th), math.sin(th)
    for name in ("veh", "road", "lights", "stops", "peds", "route"):
        a = batch[name].clone()
        x, y = a[..., 0].clone(), a[..., 1].clone()
        a[..., 0], a[..., 1], a[..., 2] = c * x - s * y + dx, s * x + c * y + dy, a[..., 2] + th
        out[name] = torch.where(batch[name + "_mask"][..., None], a, batch[name])
    return out


def test_rigid_motion_leaves_predictions_unchanged():
    model, b = tiny(), scene_batch()
    with torch.no_grad():
        p0 = model(b)
        p1 = model(_rigid(b, 1.3, -0.7, 2.1))
    m = b["veh_mask"]
    assert p0.mean[m].abs().max() > 1e-3  # the check below is not trivially true
    torch.testing.assert_close(p1.mean[m], p0.mean[m], atol=1e-4, rtol=0)
    torch.testing.assert_close(p1.logits[m], p0.logits[m], atol=1e-4, rtol=0)


def test_permuting_other_vehicles_permutes_outputs():
    model, b = tiny(), scene_batch()
    A = b["veh"].shape[1]
    perm = torch.cat([torch.zeros(1, dtype=torch.long), 1 + torch.randperm(A - 1, generator=torch.Generator().manual_seed(1))])
    bp = dict(b, veh=b["veh"][:, perm], veh_mask=b["veh_mask"][:, perm])
    with torch.no_grad():
        p0, p1 = model(b), model(bp)
    m = bp["veh_mask"]
    torch.testing.assert_close(p1.mean[m], p0.mean[:, perm][m], atol=1e-5, rtol=0)
    torch.testing.assert_close(p1.logits[m], p0.logits[:, perm][m], atol=1e-5, rtol=0)


def test_padded_entries_change_nothing():
    model, b = tiny(), scene_batch()
    g = torch.Generator().manual_seed(2)
    padded = dict(b)
    for name, extra in (("veh", 5), ("road", 30), ("lights", 3), ("peds", 2)):
        a, m = b[name], b[name + "_mask"]
        junk = torch.randn(a.shape[0], extra, a.shape[2], generator=g) * 3
        padded[name] = torch.cat([a, junk], 1)
        padded[name + "_mask"] = torch.cat([m, torch.zeros(a.shape[0], extra, dtype=torch.bool)], 1)
        if name != "veh":  # garbage in the masked rows already there, too
            padded[name] = torch.where(padded[name + "_mask"][..., None], padded[name], torch.randn(padded[name].shape, generator=g))
    with torch.no_grad():
        p0, p1 = model(b), model(padded)
    A, m = b["veh"].shape[1], b["veh_mask"]
    torch.testing.assert_close(p1.mean[:, :A][m], p0.mean[m], atol=1e-5, rtol=0)
    torch.testing.assert_close(p1.logits[:, :A][m], p0.logits[m], atol=1e-5, rtol=0)


def test_paper_preset_size():
    p = preset("paper")
    assert 1.8e6 <= count_parameters(P2DBM(p.model, p.features)) <= 2.0e6


def test_output_shapes_and_context_reuse():
    model, b = tiny(), scene_batch(n=1)
    with torch.no_grad():
        ctx = model.encode_context(b)
        rollouts = {k: v.expand(5, *v.shape[1:]) for k, v in b.items()}  # B = 5 rollouts, one context
        p = model(rollouts, context=ctx)
        ref = model(b)
    A = b["veh"].shape[1]
    assert p.mean.shape == (5, A, 4, 8, 4) and p.std.shape == p.mean.shape and p.logits.shape == (5, A, 4)
    assert (p.std > 0).all()
    torch.testing.assert_close(p.mean[3], ref.mean[0], atol=1e-5, rtol=0)


@pytest.mark.parametrize("variant", ["multimodal", "unimodal", "cvae"])
def test_loss_with_only_the_ego_is_finite(variant):
    model = tiny(variant).train()
    fc = FeatureConfig()
    b = to_tensors(featurize(make_episode(5, n_scenes=1, n_vehicles=0), fc))
    assert int(b["veh_mask"].sum()) == 1
    fut = torch.zeros(1, b["veh"].shape[1], 8, 4)
    fut[0, 0, :, 0] = torch.linspace(0.1, 0.8, 8)
    fm = torch.zeros(1, b["veh"].shape[1], 8, dtype=torch.bool)
    fm[0, 0] = True
    pred = model(b, future=(fut, fm) if variant == "cvae" else None)
    total, _ = loss(pred, fut, fm, b["veh_mask"])
    total.backward()
    assert torch.isfinite(total)
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_rigid_motion_of_the_scene_itself_leaves_predictions_unchanged():
    """Featurizer and model together: move every pose of the Scene (the ego leaves the origin)."""
    model, fc = tiny(), FeatureConfig()
    scene = make_episode(4, n_scenes=1, n_vehicles=8, n_lanes=3)[0]
    moved = dataclasses.replace(scene)
    c, s, dx, dy, th = math.cos(0.9), math.sin(0.9), 37.0, -12.0, 0.9
    for block in ("vehicles", "road", "lights", "stops", "pedestrians", "route"):
        a = getattr(scene, block).copy()
        m = getattr(scene, block + "_mask")
        x, y = a[m, 0].copy(), a[m, 1].copy()
        a[m, 0], a[m, 1], a[m, 2] = c * x - s * y + dx, s * x + c * y + dy, a[m, 2] + th
        setattr(moved, block, a)
    with torch.no_grad():
        p0 = model(to_tensors(featurize([scene], fc)))
        p1 = model(to_tensors(featurize([moved], fc)))
    assert p0.mean.shape == p1.mean.shape
    torch.testing.assert_close(p1.mean, p0.mean, atol=1e-4, rtol=0)
