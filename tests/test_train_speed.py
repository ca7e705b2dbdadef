"""Issue 8, training throughput: what the faster training step may not change.

Trimming a batch's padding is exact (padding is masked everywhere), on recorded SUMO scenes
with the shipped checkpoint and on stored training samples; the training-only attention path
gives inference's values and gradients; a batch cut into chunks (on threads or not) gives the
whole batch's loss and gradient."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from fixtures.scenes import make_episode, recorded_scenes
from planner_service.data.episodes import episode_samples
from planner_service.model import attention
from planner_service.model import checkpoint as ckpt
from planner_service.model.config import FeatureConfig, preset
from planner_service.model.features import featurize, to_tensors
from planner_service.model.network import P2DBM, Prediction
from planner_service.planners.p2dbm import DEFAULT_CHECKPOINT
from planner_service.train import batch_grads

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("one_torch_thread")
ROUTE_STORE = ROOT / "data" / "collect_route" / "samples-7cf67dae16"


def _padded(raw: dict) -> dict:
    return {k: torch.as_tensor(v) for k, v in raw.items()}


def _same_on_valid(a, b, vmask: torch.Tensor, atol: float = 1e-5) -> None:
    """Predictions a, b (any widths) agree on every valid vehicle of vmask [B, A]."""
    assert a.mean.abs().max() > 1e-2
    for i in range(vmask.shape[0]):
        n = int(vmask[i].sum())
        torch.testing.assert_close(a.mean[i, :n], b.mean[i, :n], atol=atol, rtol=0)
        torch.testing.assert_close(a.std[i, :n], b.std[i, :n], atol=atol, rtol=0)
        torch.testing.assert_close(a.logits[i, :n], b.logits[i, :n], atol=atol, rtol=0)


def test_trimmed_batch_forward_equals_untrimmed_and_single_scene_on_recorded_scenes():
    """The planner's forward (inference mode, shipped checkpoint) on recorded dense SUMO scenes:
    a batch of scenes of different sizes padded to the featurizer's caps, the same batch
    trimmed (`to_tensors`), and every scene alone give the same outputs within 1e-5."""
    model = ckpt.load(DEFAULT_CHECKPOINT)[0]
    rec = recorded_scenes()
    scenes = rec["suite"][:3] + rec["wide"][:2]
    raw = featurize(scenes, model.fc)
    with torch.inference_mode():
        padded, trimmed = model(_padded(raw)), model(to_tensors(raw))
        assert to_tensors(raw)["road"].shape[1] < raw["road"].shape[1]  # trimming did cut
        _same_on_valid(trimmed, padded, torch.as_tensor(raw["veh_mask"]))
        for i, s in enumerate(scenes):
            one = model(to_tensors(featurize([s], model.fc)))
            row = Prediction(trimmed.mean[i : i + 1], trimmed.std[i : i + 1], trimmed.logits[i : i + 1])
            _same_on_valid(one, row, torch.as_tensor(raw["veh_mask"][i : i + 1]))


@pytest.mark.skipif(not (ROUTE_STORE / "meta.json").is_file(), reason="data/collect_route's store is not here")
def test_trimmed_training_batch_equals_untrimmed_on_stored_samples():
    """Training samples of data/collect_route (real SUMO scenes), training mode with gradients:
    the padded and the trimmed batch give the same outputs within 1e-5 and the same loss."""
    from planner_service.data.store import Store
    from planner_service.train import forward_loss

    st = Store(ROUTE_STORE, "train")
    p = preset("cpu")
    torch.manual_seed(0)
    model = P2DBM(p.model, st.features).train()
    nv = np.asarray(st.fields["veh_mask"]).sum(1)
    raw = st.batch(np.concatenate([np.flatnonzero(nv == n)[:2] for n in (1, 4, 9, 15, int(nv.max()))]))
    pa, (la, _) = forward_loss(model, _padded(raw), 0.01)
    pb, (lb, _) = forward_loss(model, to_tensors(raw), 0.01)
    _same_on_valid(pb, pa, torch.as_tensor(raw["veh_mask"]))
    assert float(la) == pytest.approx(float(lb), rel=1e-5)


def _raw_batch(n_seeds: int = 4) -> dict:
    samples = [s for seed in range(n_seeds) for s in list(episode_samples(make_episode(seed, 10, n_vehicles=3 + 2 * seed),
                                                                          FeatureConfig()))[:3]]
    return {k: np.stack([s[k] for s in samples]) for k in samples[0]}


def _grads(model: P2DBM, **kw) -> tuple[float, list]:
    torch.manual_seed(1)
    model.zero_grad(set_to_none=True)
    l, _ = batch_grads(model, _raw_batch(), 0.01, **kw)
    return float(l), [None if q.grad is None else q.grad.clone() for q in model.parameters()]


def _assert_same_grads(a: list, b: list, rtol: float = 1e-4) -> None:
    scale = max(float(g.abs().max()) for g in a if g is not None)
    for ga, gb in zip(a, b):
        assert (ga is None) == (gb is None)
        if ga is not None:
            torch.testing.assert_close(gb, ga, atol=rtol * scale, rtol=0)


def test_training_attention_path_gives_inference_values_and_gradients():
    """The decoder's training path (keys and values gathered apart) = the inference path:
    the same outputs, bit for bit, and the same gradients; without gradients inference's own
    path runs, with the same outputs."""
    torch.manual_seed(0)
    model = P2DBM(dataclasses.replace(preset("cpu").model), FeatureConfig()).train()
    b = to_tensors(_raw_batch())
    out = {}
    for path in ("gather", "split"):
        attention.RelPoseCrossAttention.train_path = path
        try:
            model.zero_grad(set_to_none=True)
            pred = model(b)
            (pred.mean.square().sum() + pred.logits.sum()).backward()
            out[path] = pred.mean.detach(), [q.grad.clone() for q in model.parameters() if q.grad is not None]
        finally:
            attention.RelPoseCrossAttention.train_path = "split"
    assert torch.equal(out["gather"][0], out["split"][0])
    _assert_same_grads(out["gather"][1], out["split"][1], 1e-6)
    with torch.no_grad():
        assert torch.equal(model(b).mean, out["gather"][0])


@pytest.mark.parametrize("chunks,threads", [(2, 1), (3, 2), (2, 2)])
def test_a_batch_in_chunks_gives_the_whole_batch_loss_and_gradient(chunks, threads):
    """Each chunk trimmed by itself and averaged over the whole batch's counts: the sum of the
    chunks' losses and gradients is the whole batch's (float rounding aside), on threads or not."""
    torch.manual_seed(0)
    model = P2DBM(preset("cpu").model, FeatureConfig()).train()
    l1, g1 = _grads(model)
    lc, gc = _grads(model, chunks=chunks, threads=threads)
    assert lc == pytest.approx(l1, rel=1e-5)
    _assert_same_grads(g1, gc)
    lr, gr = _grads(model, chunks=chunks, threads=threads)  # deterministic: summed in chunk order
    assert lr == lc and all(torch.equal(a, b) for a, b in zip(gr, gc) if a is not None)


def test_models_that_draw_random_numbers_run_their_chunks_in_order():
    """A CVAE draws its latents: its chunks run one after the other, so threads change nothing."""
    from planner_service.train import draws_random

    torch.manual_seed(0)
    model = P2DBM(preset("cpu", "cvae").model, FeatureConfig()).train()
    assert draws_random(model) and not draws_random(P2DBM(preset("cpu").model, FeatureConfig()))
    la, ga = _grads(model, chunks=2, threads=1)
    lb, gb = _grads(model, chunks=2, threads=2)
    assert la == lb
    _assert_same_grads(ga, gb, 0.0)
