"""Expert iteration: the search's plans beside a collection become the ego's training targets.

A synthetic on-policy set whose demonstrator (standing in for the search) planned something
other than what the logged future shows: it meant to accelerate at 2 m/s^2 where the logged ego
keeps its speed. Real store building and real training steps (`train`), no mocks."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import msgpack
import numpy as np
import pytest
import torch

from fixtures.scenes import write_collection
from planner_service.data.episodes import read_episode
from planner_service.data.search_plans import ego_targets, plan_future, read_targets, targets_path
from planner_service.data.store import Store, ensure_store
from planner_service.model import checkpoint
from planner_service.model.config import FeatureConfig, Preset, TrainConfig
from planner_service.model.features import to_tensors
from planner_service.model.network import P2DBM
from planner_service.train import train
from planner_service.wire import Target, encode_target
from tests.test_model import TINY

pytestmark = pytest.mark.usefixtures("one_torch_thread")
ACCEL_MPS2 = 2.0


def _demonstrator_plan(v0: float, fc: FeatureConfig) -> np.ndarray:
    """[H, 4] metres in the ego frame: straight ahead, accelerating."""
    t = np.arange(1, fc.horizon + 1) * fc.step_s
    return np.stack([v0 * t + 0.5 * ACCEL_MPS2 * t ** 2, 0 * t, 0 * t, v0 + ACCEL_MPS2 * t], 1).astype(np.float32)


def _add_targets(root: Path, fc: FeatureConfig) -> None:
    """A targets file beside every episode, as `p2dbm collect` writes for a search driver."""
    for path in sorted(root.glob("*/*.scenes")):
        with targets_path(path).open("wb") as f:
            for sc in read_episode(path):
                t = Target(sc.run_id, sc.seq, 1.0, 0.0, 0.0, 1.0, mode=0, mode_values=np.ones(3, np.float32),
                           plan=_demonstrator_plan(sc.ego_speed_mps, fc))
                f.write(msgpack.packb(encode_target(t), use_bin_type=True))


def _collection(tmp_path: Path, fc: FeatureConfig) -> Path:
    root = write_collection(tmp_path / "c", range(0, 1), range(50, 51), n_scenes=12)
    _add_targets(root, fc)
    return root


def _preset(epochs: int) -> Preset:
    return Preset(dataclasses.replace(TINY, dropout=0.0), TrainConfig(batch_size=4, epochs=epochs, lr=2e-3),
                  FeatureConfig())


def _ego_ade_to_plan(model: P2DBM, store_dir: Path) -> float:
    """Mean distance (m) of the most likely ego mode to the demonstrator's plan, train split."""
    model.eval()
    st = Store(store_dir, "train")
    b = st.batch(np.arange(len(st)))
    with torch.no_grad():
        pred = model(to_tensors({k: torch.as_tensor(v) for k, v in b.items()}))
    k = pred.logits[:, 0].argmax(-1)  # [B] the ego's most likely mode
    ego = pred.mean[torch.arange(len(k)), 0, k, :, :2].numpy()  # [B, H, 2]
    m = b["ego_plan_mask"]
    d = np.linalg.norm(ego - b["ego_plan"][..., :2], axis=-1) * st.features.scale_m
    return float(d[m].mean())


def test_store_carries_the_plans_in_fut_units(tmp_path):
    fc = FeatureConfig()
    root = _collection(tmp_path, fc)
    sdir = ensure_store(root, fc, progress=False)
    st = Store(sdir, "train")
    assert "ego_plan" in st.fields and st.fields["ego_plan"].shape[1:] == (fc.horizon, 4)
    b = st.batch(np.arange(len(st)))
    assert b["ego_plan_mask"].all()
    first = read_episode(sorted((root / "train").glob("*.scenes"))[0])[0]
    want = _demonstrator_plan(first.ego_speed_mps, fc)
    np.testing.assert_allclose(b["ego_plan"][0, :, 0] * fc.scale_m, want[:, 0], rtol=1e-5)
    np.testing.assert_allclose(b["ego_plan"][0, :, 3] * fc.scale_m, ACCEL_MPS2 * np.arange(1, fc.horizon + 1)
                               * fc.step_s, rtol=1e-4)
    swapped = ego_targets(b, "plan")
    assert np.array_equal(swapped["fut"][:, 0], b["ego_plan"]) and np.array_equal(swapped["fut"][:, 1:], b["fut"][:, 1:])
    assert ego_targets(b, "logged") is b
    with pytest.raises(ValueError, match="ego_target"):
        ego_targets(b, "oracle")


def test_a_held_or_foreign_target_is_masked():
    fc = FeatureConfig()
    from fixtures.scenes import make_episode

    sc = make_episode(1, 2)[0]
    plan = _demonstrator_plan(5.0, fc)
    held = Target(sc.run_id, sc.seq, 1, 0, 0, 1, mode=0, plan=plan)  # no candidate values: a held plan
    other = Target(sc.run_id, sc.seq + 1, 1, 0, 0, 1, mode=0, mode_values=np.ones(2, np.float32), plan=plan)
    assert not plan_future(sc, held, fc)[1].any() and not plan_future(sc, other, fc)[1].any()
    assert not plan_future(sc, None, fc)[1].any()


def test_training_on_the_plans_moves_the_most_likely_ego_mode_to_the_demonstrator(tmp_path):
    """Real training: on the plans, the most likely ego mode ends up far nearer the
    demonstrator's plan than before, and nearer than the same run trained on the logged future."""
    fc = FeatureConfig()
    root = _collection(tmp_path, fc)
    sdir = ensure_store(root, fc, progress=False)
    p = _preset(40)
    torch.manual_seed(p.train.seed)  # the weights train() starts from
    before = _ego_ade_to_plan(P2DBM(p.model, p.features), sdir)
    for path in (tmp_path / "plan.pt", tmp_path / "logged.pt"):
        meta = train(root, path, p, "tiny", progress=False, val_batches=1, ego_target=path.stem)
        assert meta["ego_target"] == path.stem
    on_plan, on_logged = (_ego_ade_to_plan(checkpoint.load(tmp_path / f"{n}.pt")[0], sdir) for n in ("plan", "logged"))
    assert on_plan < 0.5 * on_logged, (on_plan, on_logged)
    assert on_plan < 0.25 * before, (on_plan, before)
    assert read_targets(sorted((root / "train").glob("*.scenes"))[0]) is not None


def test_il_speed_step_takes_the_modes_later_speed():
    """il's target speed from a later step of the most likely mode (speed_step); out of range: one error."""
    from fixtures.scenes import recorded_scenes
    from planner_service import planners

    scene = next(iter(recorded_scenes().values()))[0]
    t0, t2 = (planners.make("il", speed_step=k).plan(scene) for k in (0, 2))
    assert (t0.x_m, t0.y_m) == (t2.x_m, t2.y_m) and t0.plan.tolist() == t2.plan.tolist()
    assert t0.speed_mps == pytest.approx(max(float(t0.plan[0, 3]), 0.0), rel=1e-6)
    assert t2.speed_mps == pytest.approx(max(float(t2.plan[2, 3]), 0.0), rel=1e-6)
    with pytest.raises(ValueError, match="speed_step"):
        planners.make("il", speed_step=8)


def test_ego_modes_only_keeps_the_world_model_and_moves_the_ego_modes(tmp_path):
    """`train_only="ego-modes"` with a new ego adapter, from an --init model without one: every
    weight but the ego's own is bit-identical afterwards, and so is every other vehicle's
    forecast; the ego's most likely mode came nearer the demonstrator's plan."""
    fc = FeatureConfig()
    root = _collection(tmp_path, fc)
    sdir = ensure_store(root, fc, progress=False)
    train(root, tmp_path / "init.pt", _preset(20), "tiny", progress=False, val_batches=1)
    init, _ = checkpoint.load(tmp_path / "init.pt")
    p = _preset(30)
    p = dataclasses.replace(p, model=dataclasses.replace(p.model, ego_adapter=16))
    meta = train(root, tmp_path / "ego.pt", p, "tiny", progress=False, val_batches=1, ego_target="plan",
                 train_only="ego-modes", init=tmp_path / "init.pt")
    assert meta["train_only"] == "ego-modes"
    ego, _ = checkpoint.load(tmp_path / "ego.pt")
    a, b = init.state_dict(), ego.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a if k != "anchors_ego"), [k for k in a if not torch.equal(a[k], b[k])]
    assert not torch.equal(a["anchors_ego"], b["anchors_ego"]) and sorted(set(b) - set(a))[0].startswith("ego_adapter.")
    st = Store(sdir, "train")
    batch = to_tensors({k: torch.as_tensor(v) for k, v in st.batch(np.arange(len(st))).items()})
    with torch.no_grad():
        pa, pb = init.eval()(batch), ego.eval()(batch)
    assert torch.equal(pa.mean[:, 1:], pb.mean[:, 1:]) and torch.equal(pa.logits[:, 1:], pb.logits[:, 1:])
    before, after = _ego_ade_to_plan(init, sdir), _ego_ade_to_plan(ego, sdir)
    assert after < 0.7 * before, (after, before)
    with pytest.raises(ValueError, match="train_only"):
        train(root, tmp_path / "x.pt", p, "tiny", progress=False, train_only="heads")


def test_the_searchs_choices_teach_the_ego_logits_alone(tmp_path):
    """`--ego-target choice` with `--train-only ego-logits`: a demonstrator that always chose
    ego mode 2 of the model's 4; afterwards mode 2 is the ego's most likely mode nearly
    everywhere, and every trajectory (the ego's too) and the others' logits are bit-identical."""
    fc = FeatureConfig()
    root = write_collection(tmp_path / "c", range(0, 1), range(50, 51), n_scenes=12)
    K = TINY.modes
    for path in sorted(root.glob("*/*.scenes")):
        with targets_path(path).open("wb") as f:
            for sc in read_episode(path):
                t = Target(sc.run_id, sc.seq, 1.0, 0.0, 0.0, 1.0, mode=2, mode_values=np.arange(K, dtype=np.float32),
                           plan=_demonstrator_plan(sc.ego_speed_mps, fc))
                f.write(msgpack.packb(encode_target(t), use_bin_type=True))
    sdir = ensure_store(root, fc, progress=False)
    st = Store(sdir, "train")
    assert (st.batch(np.arange(len(st)))["ego_choice"] == [2, K]).all()
    train(root, tmp_path / "init.pt", _preset(10), "tiny", progress=False, val_batches=1)
    init, _ = checkpoint.load(tmp_path / "init.pt")
    p = _preset(30)
    p = dataclasses.replace(p, model=dataclasses.replace(p.model, ego_logit_adapter=16))
    with pytest.raises(ValueError, match="ego-logit-adapter"):
        train(root, tmp_path / "x.pt", _preset(1), "tiny", progress=False, train_only="ego-logits")
    train(root, tmp_path / "choice.pt", p, "tiny", progress=False, val_batches=1, ego_target="choice",
          train_only="ego-logits", init=tmp_path / "init.pt")
    new, _ = checkpoint.load(tmp_path / "choice.pt")
    batch = to_tensors({k: torch.as_tensor(v) for k, v in st.batch(np.arange(len(st))).items()})
    with torch.no_grad():
        pa, pb = init.eval()(batch), new.eval()(batch)
    assert torch.equal(pa.mean, pb.mean) and torch.equal(pa.logits[:, 1:], pb.logits[:, 1:])
    before, after = ((x.logits[:, 0].argmax(-1) == 2).float().mean().item() for x in (pa, pb))
    assert after > 0.9 and after > before, (before, after)
