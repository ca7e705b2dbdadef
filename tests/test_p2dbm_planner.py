"""The closed-loop planner on synthetic scenes with a tiny random checkpoint (no SUMO)."""
import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fixtures.scenes import recorded_scenes, synthetic_scene  # noqa: E402
from planner_service import planners  # noqa: E402
from planner_service.model import checkpoint as ckpt  # noqa: E402
from planner_service.model.config import preset  # noqa: E402
from planner_service.model.network import P2DBM  # noqa: E402


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    p = preset("cpu")
    cfg = dataclasses.replace(p.model, dim=32, heads=2, enc_layers=1, dec_layers=1)
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ck") / "tiny.pt"
    ckpt.save(path, P2DBM(cfg, p.features), {"note": "random weights for tests"})
    return path


def scene(seq=0):
    s = synthetic_scene(seq=seq, vehicles=12, road=300, seed=1)
    s.ego_world[:] = (100.0, 20.0, 0.3, s.ego_speed_mps)
    return s


@pytest.mark.parametrize("name", ["p2dbm", "open_loop"])
def test_plan_is_finite_and_scores_every_ego_mode(tiny_checkpoint, name):
    pl = planners.make(name, checkpoint=tiny_checkpoint, samples=2, plan_steps=3)
    pl.reset("r", 0)
    t = pl.plan(scene())
    assert np.isfinite([t.x_m, t.y_m, t.yaw_rad, t.speed_mps]).all() and t.speed_mps >= 0
    assert t.mode_values.shape == (8,) and np.isfinite(t.mode_values).all()
    assert t.mode == int(np.argmax(t.mode_values))
    assert t.plan.shape == (8, 4) and np.allclose(t.plan[0, :2], [t.x_m, t.y_m])
    assert pl.info()["checkpoint_sha256"]


def test_same_seed_same_plan(tiny_checkpoint):
    a = planners.make("p2dbm", checkpoint=tiny_checkpoint, samples=2, plan_steps=2)
    b = planners.make("p2dbm", checkpoint=tiny_checkpoint, samples=2, plan_steps=2)
    a.reset("r", 5), b.reset("r", 5)
    ta, tb = a.plan(scene()), b.plan(scene())
    assert np.array_equal(ta.mode_values, tb.mode_values) and ta.x_m == tb.x_m


def test_held_plan_between_replans(tiny_checkpoint):
    pl = planners.make("p2dbm", checkpoint=tiny_checkpoint, samples=2, plan_steps=2, replan_every=5)
    pl.reset("r", 0)
    first = pl.plan(scene(0))
    nxt = pl.plan(scene(1))  # same ego pose, 0.1 s later: the held plan's point 0.6 s ahead
    assert nxt.mode == first.mode and np.array_equal(nxt.mode_values, first.mode_values)
    # the ego did not move, so the answer is the held plan 0.6 s ahead: 1/5 of the way from
    # its 0.5 s point to its 1.0 s point
    want = first.plan[0, :2] + 0.2 * (first.plan[1, :2] - first.plan[0, :2])
    assert np.allclose([nxt.x_m, nxt.y_m], want, atol=1e-4)
    assert pl.plan(scene(5)).compute_ms > 0  # seq 5: a fresh replan


def test_needs_a_multimodal_checkpoint(tmp_path):
    p = preset("cpu", "unimodal")
    path = tmp_path / "uni.pt"
    ckpt.save(path, P2DBM(dataclasses.replace(p.model, dim=32, heads=2, enc_layers=1, dec_layers=1), p.features), {})
    with pytest.raises(ValueError, match="multimodal"):
        planners.make("p2dbm", checkpoint=path)


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        planners.make("p2dbm", checkpoint=tmp_path / "nope.pt")


def _recorded_scenes(n):
    return recorded_scenes()["suite"][:n]


@pytest.mark.usefixtures("one_torch_thread")
@pytest.mark.parametrize("name", ["p2dbm", "p2dbm_route"])
def test_pruning_collided_rollouts_is_exact_on_recorded_scenes(name):
    """Dropping collided rollouts from the model's batch changes no value (recorded dense SUMO
    scenes, the shipped checkpoint), bit for bit on one torch thread (as the other exactness
    tests; with two, MKL splits a matmul by its row count, so a smaller batch can round a row
    differently: 1.2e-7 on an AMD EPYC)."""
    out = {}
    for prune in (False, True):
        pl = planners.make(name, samples=2, prune_collided=prune)
        out[prune] = []
        for i, s in enumerate(_recorded_scenes(3)):
            pl.reset("r", i)
            out[prune].append(pl.search(s)[:2])
    for (ka, va), (kb, vb) in zip(out[False], out[True]):
        assert ka == kb and np.array_equal(va, vb)


def test_rollouts_reselect_the_route_tokens_of_the_moved_ego():
    """At the planned pose the re-selected route tokens are the featurizer's own (and the
    model's step is the same); an ego moved 30 m along its route sees points further on."""
    from planner_service.model.features import _select_route
    from planner_service.planners.search import forecast as P

    pl = planners.make("p2dbm", samples=1)
    fcfg = pl.model.fc
    for s in _recorded_scenes(3):
        q = s.route[s.route_mask].astype(np.float64)
        want = sorted(_select_route(q, s.vehicles[0, :3].astype(np.float64), fcfg).tolist())
        with torch.inference_mode():
            fc = P.forecast(pl.model, s, reselect_route=True)
            veh, vmask = fc.feats["veh"], fc.feats["veh_mask"]
            got = P.route_tokens(veh[:, 0], fc.route_xy, fcfg)[0]
            assert sorted(np.flatnonzero(got.numpy()).tolist()) == want
            z = torch.zeros(veh.shape[:2], dtype=torch.long)
            a = pl.model.rollout_step(veh, vmask, fc.ctx, z)
            b = pl.model.rollout_step(veh, vmask, P.with_route(fc, veh[:, 0], fcfg), z)
            assert torch.allclose(a, b, atol=1e-5)
            moved = veh.clone()
            moved[:, 0, :2] = fc.route_xy[min(15, len(q) - 1)]  # ~30 m on, route points 2 m apart
            later = np.flatnonzero(P.route_tokens(moved[:, 0], fc.route_xy, fcfg)[0].numpy())
            assert later.min() > min(want)
