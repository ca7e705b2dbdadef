"""One loaded model per process: learned planners share it read-only; threads are the process's."""
import dataclasses
import hashlib
import os
import shutil

import pytest

torch = pytest.importorskip("torch")

from fixtures.scenes import synthetic_scene  # noqa: E402
from planner_service import planners  # noqa: E402
from planner_service.model import checkpoint as ckpt  # noqa: E402
from planner_service.model.config import preset  # noqa: E402
from planner_service.model.network import P2DBM  # noqa: E402
from planner_service.planners.learned import load_model  # noqa: E402


def _tiny(path, seed):
    p = preset("cpu")
    cfg = dataclasses.replace(p.model, dim=32, heads=2, enc_layers=1, dec_layers=1)
    torch.manual_seed(seed)
    ckpt.save(path, P2DBM(cfg, p.features), {"note": f"random weights, seed {seed}"})
    return path


@pytest.fixture
def tiny(tmp_path):
    return _tiny(tmp_path / "tiny.pt", 0)


def test_planners_of_one_file_share_one_frozen_model(tiny):
    a = planners.make("il", checkpoint=tiny)
    b = planners.make("il", checkpoint=tiny)
    assert a is not b and a.model is b.model
    assert a.sha256 == hashlib.sha256(tiny.read_bytes()).hexdigest() == a.info()["checkpoint_sha256"]
    assert not a.model.training
    assert not any(p.requires_grad for p in a.model.parameters())
    # the shared model answers both runs the same
    s = synthetic_scene("r", seq=0, vehicles=8, road=100, seed=2)
    assert (a.plan(s).plan == b.plan(s).plan).all()


def test_a_rewritten_checkpoint_is_loaded_again(tiny, tmp_path):
    first = load_model(tiny)
    other = _tiny(tmp_path / "other.pt", 1)
    shutil.copyfile(other, tiny)
    st = os.stat(tiny)
    os.utime(tiny, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a new mtime even on a coarse clock
    second = load_model(tiny)
    assert second.model is not first.model
    assert second.sha256 == hashlib.sha256(other.read_bytes()).hexdigest() != first.sha256
    assert load_model(tiny) is second


def test_a_missing_checkpoint_is_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        planners.make("il", checkpoint=tmp_path / "missing.pt")


def test_a_bare_checkpoint_name_is_looked_up_among_the_shipped_ones(tmp_path, monkeypatch):
    from planner_service.planners.learned import CHECKPOINT_DIR, checkpoint_path
    monkeypatch.chdir(tmp_path)  # no such file here
    assert checkpoint_path("cpu_multimodal.pt", CHECKPOINT_DIR / "x.pt") == CHECKPOINT_DIR / "cpu_multimodal.pt"
    p = planners.make("p2dbm", checkpoint="cpu_multimodal_routeframe_relax.pt")
    assert p.info()["checkpoint"] == str(CHECKPOINT_DIR / "cpu_multimodal_routeframe_relax.pt")
    (tmp_path / "cpu_multimodal.pt").write_bytes(b"")  # a file of that name here wins
    assert checkpoint_path("cpu_multimodal.pt", CHECKPOINT_DIR / "x.pt").name == "cpu_multimodal.pt"
    assert not checkpoint_path("cpu_multimodal.pt", CHECKPOINT_DIR / "x.pt").is_absolute()
    with pytest.raises(ValueError, match="not found"):
        planners.make("il", checkpoint="no_such_checkpoint.pt")


def test_threads_set_the_process_not_the_planner(tiny):
    n = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        p = planners.make("il", checkpoint=tiny, threads=1)
        assert torch.get_num_threads() == 1
        assert "threads" not in str({k: v for k, v in p.info().items() if k != "checkpoint"})  # not the planner's
        with pytest.raises(ValueError, match="threads"):
            planners.make("il", checkpoint=tiny, threads=-1)
    finally:
        torch.set_num_threads(n)
