"""PlanT, the paper's sixth baseline: the model's shapes and masks, overfitting a tiny batch,
train_plant's checkpoints and --resume, the CLI's errors, and planning on recorded SUMO scenes."""
from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest
import torch

from fixtures.scenes import make_episode, recorded_scenes, write_collection
from planner_service.data.episodes import episode_samples
from planner_service.model.features import featurize, to_tensors
from planner_service.plant.model import PlanT, PlanTConfig, load_plant
from planner_service.plant.planner import make_plant
from planner_service.plant.train import PLANT_FEATURES, ego_errors, ego_l1, train_plant
from planner_service.planners.base import file_sha256

pytestmark = pytest.mark.usefixtures("one_torch_thread")
TINY = PlanTConfig(d_model=32, layers=2, heads=2, gru_hidden=32, dropout=0.0)
FC = PLANT_FEATURES


def _samples(seeds=(1, 2), per=2, n_scenes=12) -> list[dict]:
    return [s for seed in seeds for s in list(episode_samples(make_episode(seed, n_scenes), FC))[:per]]


def _batch(samples: list[dict]) -> dict:
    return to_tensors({k: np.stack([s[k] for s in samples]) for k in samples[0]})


def _ade(model: PlanT, b: dict) -> float:
    with torch.no_grad():
        e = ego_errors(model.eval()(b), b["fut"], b["fut_mask"], FC.scale_m)
    return e["ade_sum"] / e["ade_n"]


def test_output_shape_and_padding_vehicles_change_nothing():
    torch.manual_seed(0)
    model = PlanT(TINY, FC).eval()
    samples = _samples((1, 3), per=1)
    assert samples[0]["veh_mask"].sum() != samples[1]["veh_mask"].sum()  # the batch pads one of them
    with torch.no_grad():
        both = model(_batch(samples))  # [2, H, 4]
        alone = [model(_batch([s]))[0] for s in samples]
        assert both.shape == (2, FC.horizon, 4)
        for i in range(2):
            assert torch.allclose(both[i], alone[i], atol=1e-5)
        b = _batch(samples[:1])
        garbage = {**b, "veh": torch.cat([b["veh"], torch.full((1, 5, 7), 7.0)], 1),
                   "veh_mask": torch.cat([b["veh_mask"], torch.zeros(1, 5, dtype=torch.bool)], 1)}
        assert torch.allclose(model(garbage), alone[0][None], atol=1e-5)
        far, near = (torch.tensor([[[x / FC.scale_m, 0.0, 0.0, 0.2, 0.09, 0.036, 0.3]]]) for x in (60.0, 10.0))
        extra = {k: {**b, "veh": torch.cat([b["veh"], v], 1), "veh_mask": torch.cat([b["veh_mask"],
                 torch.ones(1, 1, dtype=torch.bool)], 1)} for k, v in (("far", far), ("near", near))}
        assert torch.allclose(model(extra["far"]), alone[0][None], atol=1e-5)  # beyond 50 m: no token
        assert not torch.allclose(model(extra["near"]), alone[0][None], atol=1e-4)  # within: it counts


def test_tiny_plant_overfits_a_tiny_batch():
    """The ego's ADE on four samples falls at least fivefold (capacity and gradients)."""
    torch.manual_seed(0)
    model, b = PlanT(TINY, FC), _batch(_samples((1, 2), per=2))
    before = _ade(model, b)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    model.train()
    for _ in range(300):
        loss = ego_l1(model(b), b["fut"], b["fut_mask"])
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = _ade(model, b)
    assert after * 5 <= before, (before, after)


@pytest.fixture(scope="module")
def collection(tmp_path_factory):
    return write_collection(tmp_path_factory.mktemp("plant") / "coll", range(0, 6), range(100, 102), n_scenes=20)


def _train(coll, out, epochs, resume=False, stop=None):
    return train_plant(coll, out, epochs, batch_size=16, lr=3e-3, threads=1, resume=resume, cfg=TINY,
                       progress=False, command="test", stop_after_epochs=stop)


@pytest.fixture(scope="module")
def trained(collection, tmp_path_factory):
    """A tiny PlanT trained 2 epochs on the synthetic collection."""
    out = tmp_path_factory.mktemp("plant_ckpt") / "plant.pt"
    _train(collection, out, 2)
    return out


def test_train_plant_writes_checkpoint_curve_and_resumes_exactly(collection, trained, tmp_path):
    blob = torch.load(trained, weights_only=True)  # no pickled objects
    assert set(blob) == {"state_dict", "meta_json", "train_state"}
    with open(trained.with_suffix(".csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [1, 2] and all(float(r["ade_m"]) > 0 for r in rows)
    assert trained.with_suffix(".png").stat().st_size > 0
    model, meta = load_plant(trained)
    assert meta["epochs_done"] == 2 and model.cfg == TINY and model.fc == FC
    out = tmp_path / "split.pt"  # stopped after one epoch of two, then resumed: the same weights
    assert _train(collection, out, 2, stop=1)["epochs_done"] == 1
    meta2 = _train(collection, out, 2, resume=True)
    assert meta2["epochs_done"] == 2 and meta2["resumed"] == ["test"]
    resumed = load_plant(out)[0].state_dict()
    for k, v in model.state_dict().items():
        assert torch.equal(v, resumed[k]), k
    assert _train(collection, out, 2, resume=True)["epochs_this_call"] == 0  # all done: nothing trained


def test_cli_errors_are_one_line(tmp_path):
    for args, what in ((["--data", str(tmp_path / "none"), "--out", str(tmp_path / "x.pt")], "not a directory"),
                       (["--data", str(tmp_path), "--out", str(tmp_path / "x.pt"), "--resume"], "not found")):
        r = subprocess.run([sys.executable, "-m", "p2dbm_cli", "train-plant", *args], capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 2 and what in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        make_plant(checkpoint=tmp_path / "nope.pt")


def test_plant_plans_on_recorded_scenes(trained):
    """Recorded dense SUMO scenes: a finite Target, ahead of a moving ego, with a plan of H rows
    that starts at the Target."""
    planner = make_plant(checkpoint=trained)
    assert planner.name == "plant" and planner.info()["checkpoint_sha256"] == file_sha256(trained)
    scenes = recorded_scenes()["suite"]
    assert any(s.ego_speed_mps > 1.0 for s in scenes)
    for s in scenes:
        t = planner.plan(s)
        assert (t.run_id, t.seq) == (s.run_id, s.seq)
        assert t.plan.shape == (FC.horizon, 4) and np.isfinite(t.plan).all()
        assert np.isfinite([t.x_m, t.y_m, t.yaw_rad, t.speed_mps]).all() and t.speed_mps >= 0
        assert np.allclose(t.plan[0, :3], [t.x_m, t.y_m, t.yaw_rad], atol=1e-5)
        if s.ego_speed_mps > 1.0:
            assert t.x_m > 0, (s.ego_speed_mps, t.x_m)
    with torch.no_grad():  # the planner's forward pass is the model's on the featurized scene
        direct = planner.model(to_tensors(featurize(scenes[:1], FC)))[0, 0, 0] * FC.scale_m
    assert abs(float(direct) - planner.plan(scenes[0]).x_m) < 1e-4
