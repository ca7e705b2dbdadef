"""Training: overfitting a tiny batch, every variant, checkpoints, the CLI, the IL planner."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest
import torch

from fixtures.scenes import make_episode, write_collection
from planner_service.data.episodes import episode_samples
from planner_service.model import checkpoint
from planner_service.model.config import FeatureConfig
from planner_service.model.features import to_tensors
from planner_service.model.loss import loss, metric_sums
from planner_service.model.network import P2DBM, decay_groups
from tests.test_model import tiny


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _batch(seeds=(1, 2), n_scenes=10) -> dict:
    samples = [s for seed in seeds for s in list(episode_samples(make_episode(seed, n_scenes), FeatureConfig()))[:2]]
    return to_tensors({k: torch.as_tensor(__import__("numpy").stack([s[k] for s in samples])) for k in samples[0]})


def _steps(model: P2DBM, b: dict, n: int, lr: float) -> list[float]:
    opt = torch.optim.AdamW(decay_groups(model, 0.1), lr=lr, betas=(0.9, 0.95))
    out = []
    for _ in range(n):
        pred = model(b, future=(b["fut"], b["fut_mask"]) if model.cfg.variant == "cvae" else None)
        total, _ = loss(pred, b["fut"], b["fut_mask"], b["veh_mask"])
        opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        out.append(float(total.detach()))
    return out


def _min_ade(model: P2DBM, b: dict) -> float:
    model.eval()
    with torch.no_grad():
        p = model(b)
    model.train()
    s, n = metric_sums(p.mean, p.logits, b["fut"], b["fut_mask"], b["veh_mask"])["minADE"]
    return s / n


def test_tiny_batch_overfits():
    """minADE on one sample falls at least tenfold (the Gaussian NLL itself goes negative, so
    a ratio of losses means nothing). Plain Adam, no clipping: this tests capacity and
    gradients (cosine decay, as in training, so the NLL's noise settles). 600 steps: with 400
    the fall was ~30x on an Intel Xeon (AVX-512) but 7.8x on an AMD EPYC (AVX2), whose float
    rounding takes the run elsewhere before it settles; with 600, 317x (1 thread) and 170x (2)
    there."""
    torch.manual_seed(0)
    model, b = tiny().train(), {k: v[:1] for k, v in _batch((1,)).items()}
    before = _min_ade(model, b)
    steps = 600
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * s / steps)))
    for _ in range(steps):
        total, _ = loss(model(b), b["fut"], b["fut_mask"], b["veh_mask"])
        opt.zero_grad()
        total.backward()
        opt.step()
        sched.step()
    after = _min_ade(model, b)
    assert after * 10 <= before, (before, after)


@pytest.mark.parametrize("variant", ["multimodal", "unimodal", "cvae"])
def test_every_variant_trains_without_nan(variant):
    model, b = tiny(variant).train(), _batch()
    losses = _steps(model, b, 3, 1e-3)
    assert all(map(lambda v: v == v and abs(v) < 1e6, losses))
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_checkpoint_round_trip_and_errors(tmp_path):
    model, b = tiny("cvae"), _batch()
    path = tmp_path / "m.pt"
    checkpoint.save(path, model, {"note": "x"})
    loaded, meta = checkpoint.load(path)
    assert meta["note"] == "x" and meta["model"]["variant"] == "cvae"
    z = torch.randn(b["veh"].shape[0], b["veh"].shape[1], 2, model.cfg.latent)
    with torch.no_grad():
        torch.testing.assert_close(loaded(b, z=z).mean, model(b, z=z).mean)
    with pytest.raises(checkpoint.CheckpointError, match="not found"):
        checkpoint.load(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(checkpoint.CheckpointError, match="corrupt"):
        checkpoint.load(tmp_path / "bad.pt")


def test_cli_train_eval_and_il_planner(tmp_path):
    data = write_collection(tmp_path / "c", range(0, 4), range(50, 52), n_scenes=12)
    out = tmp_path / "ck.pt"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = lambda *a: subprocess.run([sys.executable, "-m", "p2dbm_cli", *a], capture_output=True, text=True, timeout=600, env=env)  # noqa: E731
    r = run("train", "--preset", "cpu", "--data", str(data), "--out", str(out), "--epochs", "1",
            "--max-samples", "20", "--batch-size", "8", "--threads", "1", "--no-progress", "--val-batches", "1")
    assert r.returncode == 0, r.stderr
    assert out.is_file() and out.with_suffix(".csv").is_file() and out.with_suffix(".png").is_file()
    r = run("forecast-eval", "--checkpoint", str(out), "--data", str(data), "--threads", "1")
    assert r.returncode == 0, r.stderr
    assert "constant velocity" in r.stdout and "minFDE@8" in r.stdout and "ego minFDE@8" in r.stdout
    assert "| synthetic |" in r.stdout and "most likely ego mode" in r.stdout  # route following per scenario
    r = run("forecast-eval", "--checkpoint", str(tmp_path / "nope.pt"), "--data", str(data))
    assert r.returncode == 2 and "not found" in r.stderr and "Traceback" not in r.stderr

    from planner_service import planners

    p = planners.make("il", checkpoint=out)
    scene = make_episode(60, 3)[1]
    t = p.plan(scene)
    assert t.seq == scene.seq and len(t.mode_values) == 8 and t.plan.shape == (8, 4)
    assert abs(t.x_m) < 30 and abs(t.y_m) < 30 and t.speed_mps >= 0
    with pytest.raises(ValueError, match="not found"):
        planners.make("il_unimodal", checkpoint=tmp_path / "nope.pt")


def _tiny_preset(epochs: int):
    import dataclasses

    from planner_service.model.config import Preset, TrainConfig
    from tests.test_model import TINY

    return Preset(dataclasses.replace(TINY, dropout=0.0), TrainConfig(batch_size=4, epochs=epochs, lr=1e-3),
                  FeatureConfig())


@pytest.mark.parametrize("chunks,threads", [(1, 1), (2, 2)])
def test_resumed_training_continues_the_same_curve(tmp_path, chunks, threads):
    """One run of 3 epochs (7 steps each) vs the same run killed in epoch 2, 3 steps after its
    step-10 save, and resumed: the same per-epoch losses and metrics, the same final weights.
    A resume that skipped or repeated a batch, or lost the optimiser or schedule, differs.
    Also with each batch in 2 chunks on 2 threads (`p2dbm train --threads 2`'s default)."""
    import csv

    from planner_service.train import train

    data = write_collection(tmp_path / "c", range(0, 3), range(50, 52), n_scenes=10)
    kw = dict(progress=False, val_batches=2, save_every=5, store_dir=tmp_path / "store", chunks=chunks,
              threads=threads)
    whole, parts = tmp_path / "whole.pt", tmp_path / "parts.pt"
    train(data, whole, _tiny_preset(3), "tiny", **kw)
    train(data, parts, _tiny_preset(3), "tiny", stop_after_steps=13, **kw)
    p = checkpoint.read_meta(parts)["progress"]
    assert (p["global_step"], p["epoch"], p["step"]) == (10, 2, 3)  # the last save, mid-epoch 2
    train(data, parts, _tiny_preset(3), "tiny", resume=True, **kw)
    rows = lambda p: list(csv.DictReader(open(p.with_suffix(".csv"))))  # noqa: E731
    a, b = rows(whole), rows(parts)
    assert len(a) == len(b) == 3
    for ra, rb in zip(a, b):
        for k in ("train_loss", "val_loss", "minADE", "minFDE", "mode_acc", "lr"):
            assert float(ra[k]) == pytest.approx(float(rb[k]), rel=1e-5, abs=1e-7), (ra["epoch"], k)
    wa, wb = checkpoint.load(whole)[0].state_dict(), checkpoint.load(parts)[0].state_dict()
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=1e-5, atol=1e-6)
    assert checkpoint.read_meta(parts)["resumed"][0]["at_step"] == 10
    steps = lambda p: [ln.split(",")[:4] for ln in p.with_suffix(".steps.csv").read_text().splitlines()]  # noqa: E731
    assert steps(whole) == steps(parts) and len(steps(whole)) == 1 + 4  # header + steps 5, 10, 15, 20
    assert "continue this run" in parts.with_suffix(".md").read_text()
    # a control: without the optimiser state the curve would not be the same
    assert float(a[0]["train_loss"]) != pytest.approx(float(a[1]["train_loss"]), rel=1e-3)


def test_resume_cli_errors_are_one_line(tmp_path):
    data = write_collection(tmp_path / "c", range(0, 2), range(50, 51), n_scenes=8)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = lambda *a: subprocess.run([sys.executable, "-m", "p2dbm_cli", "train", *a], capture_output=True,  # noqa: E731
                                    text=True, timeout=600, env=env)
    r = run("--resume", str(tmp_path / "nope.pt"))
    assert r.returncode == 2 and "not found" in r.stderr and "Traceback" not in r.stderr
    out = tmp_path / "ck.pt"
    r = run("--preset", "cpu", "--data", str(data), "--out", str(out), "--epochs", "1", "--batch-size", "8",
            "--threads", "1", "--no-progress", "--val-batches", "1")
    assert r.returncode == 0, r.stderr
    r = run("--resume", str(out), "--lr", "0.1")
    assert r.returncode == 2 and "drop --lr" in r.stderr
    r = run("--resume", str(out), "--threads", "1", "--no-progress")
    assert r.returncode == 0 and "all 1 epochs done" in r.stdout, r.stderr
    r = run("--resume", str(out), "--epochs", "2", "--threads", "1", "--no-progress", "--val-batches", "1")
    assert r.returncode == 0 and "2 epochs" in r.stdout, r.stderr
    assert len(out.with_suffix(".csv").read_text().splitlines()) == 3  # header + 2 epochs
    assert "p2dbm train --resume" in out.with_suffix(".md").read_text()
    other = write_collection(tmp_path / "other", range(5, 7), range(60, 61), n_scenes=8)
    r = run("--resume", str(out), "--data", str(other), "--epochs", "3", "--threads", "1", "--no-progress")
    assert r.returncode == 2 and "other data" in r.stderr and "--new-data" in r.stderr, r.stderr
    r = run("--resume", str(out), "--data", str(other), "--epochs", "3", "--new-data", "--threads", "1",
            "--no-progress", "--val-batches", "1")
    assert r.returncode == 0 and "3 epochs" in r.stdout, r.stderr
    # --init: a new run from those weights; a model of another size is refused in one line
    r = run("--preset", "paper", "--data", str(data), "--out", str(tmp_path / "p.pt"), "--init", str(out),
            "--epochs", "1", "--threads", "1", "--no-progress")
    assert r.returncode == 2 and "do not fit" in r.stderr and "Traceback" not in r.stderr
