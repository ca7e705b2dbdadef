"""The route's path into the model: the encoder flag, old checkpoints, the route-following
metric of `p2dbm forecast-eval`, and (integration) that a trained model's ego modes follow the
route: mirror the route at a T junction and the modes turn the other way."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from fixtures.scenes import make_episode
from planner_service.commands.forecast_eval import route_distance_m
from planner_service.model import checkpoint, route_frame
from planner_service.model.features import featurize, to_tensors
from tests.test_model import TINY

pytestmark = pytest.mark.usefixtures("one_torch_thread")
ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "planner_service" / "checkpoints"
MOVED = ROOT / "results" / "checkpoints"  # checkpoints no registered planner loads
ROUTE_CKPT = MOVED / "cpu_multimodal_routeframe.pt"
"""Route-aware data, the route in the encoder and the ego's modes in the route's frame
(results/checkpoints/cpu_multimodal_route.pt, the same data without the route frame, moved it by -0.04 m)."""
MIN_FOLLOW_M = 2.0
"""Mirroring a left-turn route must move the ego's expected endpoint (probability-weighted over
the modes) at least this far to the right (the shipped decoder-only checkpoint: <= 0.07 m)."""


def _with_route_moved(batch: dict, dy: float) -> dict:
    b = dict(batch)
    b["route"] = batch["route"].clone()
    b["route"][..., 1] += dy
    return b


@pytest.mark.parametrize("in_encoder", [False, True])
def test_route_in_encoder_reaches_the_other_vehicles_only_with_the_flag(in_encoder):
    """Decoder only: the route reaches the ego's mode queries and nothing else, so the other
    vehicles' forecasts ignore it. In the encoder too: the ego's encoding carries it, and the
    others (who attend to the ego) see it."""
    from planner_service.model.network import P2DBM

    torch.manual_seed(0)
    model = P2DBM(dataclasses.replace(TINY, route_in_encoder=in_encoder)).eval()
    b = to_tensors(featurize(make_episode(5, n_scenes=2, n_vehicles=6, n_lanes=3)))
    assert b["route_mask"].any() and b["veh_mask"][:, 1:].any()
    with torch.no_grad():
        p0, p1 = model(b), model(_with_route_moved(b, 0.1))
    ego_change = (p0.mean[:, 0] - p1.mean[:, 0]).abs().max()
    others_change = ((p0.mean[:, 1:] - p1.mean[:, 1:]).abs() * b["veh_mask"][:, 1:, None, None, None]).max()
    assert ego_change > 0  # (an untrained model: small, but not zero)
    assert (others_change > 0) == in_encoder, float(others_change)  # masked tokens weigh exactly 0


def test_old_checkpoints_load_with_the_old_route_path():
    """The shipped checkpoints predate the flag: they load as decoder-only, 4 route points."""
    model, meta = checkpoint.load(SHIPPED / "cpu_multimodal.pt")
    assert "route_in_encoder" not in meta["model"]
    assert model.cfg.route_in_encoder is False and model.fc.route_points == 4


def _quarter_circle(radius_m: float = 20.0, n: int = 12) -> tuple[torch.Tensor, torch.Tensor]:
    """A left-turning route ahead of an ego at the origin heading +x: poses [1, n, 3] (scaled
    by 50 as the featurizer's), all valid."""
    a = torch.linspace(0.0, math.pi / 2, n, dtype=torch.float64)
    x, y = radius_m * torch.sin(a), radius_m * (1 - torch.cos(a))
    return torch.stack([x / 50, y / 50, a], -1)[None].float(), torch.ones(1, n, dtype=torch.bool)


def test_route_frame_modes_follow_the_route_and_start_at_the_ego():
    """Zero output keeps the ego where it is; pure progress stays on the route's polyline;
    lateral offset d is to the left; no route token: flagged for the paper's parametrisation."""
    poses, valid = _quarter_circle()
    ego = torch.zeros(1, 3)
    raw = torch.zeros(1, 3, 8, 4)
    raw[:, 1, :, 0] = 3.5 / 50  # 3.5 m of progress per step: 28 m along the 31 m arc
    raw[:, 2, :, 0], raw[:, 2, 0, 1] = 3.5 / 50, 1.0 / 50  # the same, 1 m to the left
    xyz, has = route_frame.ego_route_poses(raw, ego, poses, valid)
    assert has.all()
    torch.testing.assert_close(xyz[0, 0], torch.zeros(8, 3), atol=1e-6, rtol=0)
    route = poses[0, :, :2].double().numpy() * 50
    on = route_distance_m(xyz[0, 1, :, :2].double().numpy() * 50, route)
    assert on.max() < 0.05, on
    end = xyz[0, 1, -1].double().numpy()
    assert end[1] * 50 > 10.0 and 1.2 < end[2] < 1.7  # it turned left with the route
    off = route_distance_m(xyz[0, 2, 1:, :2].double().numpy() * 50, route)
    np.testing.assert_allclose(off, 1.0, atol=0.1)
    left = xyz[0, 2, -1, :2] - xyz[0, 1, -1, :2]  # the offset is to the left of the heading
    assert float(-torch.sin(xyz[0, 1, -1, 2]) * left[0] + torch.cos(xyz[0, 1, -1, 2]) * left[1]) > 0.9 / 50
    _, has = route_frame.ego_route_poses(raw, ego, poses, torch.zeros_like(valid))
    assert not has.any()


def test_route_frame_ego_mirrors_with_its_route():
    """The same raw outputs on a mirrored route give the mirrored trajectory."""
    poses, valid = _quarter_circle()
    mirrored = poses * torch.tensor([1.0, -1.0, -1.0])
    raw = torch.randn(1, 4, 8, 4, generator=torch.Generator().manual_seed(0)) * 0.02
    raw[..., 0] = raw[..., 0].abs() + 0.05
    a, _ = route_frame.ego_route_poses(raw, torch.zeros(1, 3), poses, valid)
    b, _ = route_frame.ego_route_poses(raw * torch.tensor([1.0, -1.0, -1.0, 1.0]), torch.zeros(1, 3), mirrored, valid)
    torch.testing.assert_close(a * torch.tensor([1.0, -1.0, -1.0]), b, atol=1e-5, rtol=0)


def test_route_frame_offset_relaxes_back_to_the_route():
    """An ego 3 m left of a straight route: held with relax 0, back within 0.1 m after 4 s with
    a 1 s time constant, and one step at a time (re-projected) equals the whole horizon."""
    poses = torch.tensor([[[x / 50, -3.0 / 50, 0.0] for x in range(2, 50, 4)]])
    valid = torch.ones(1, poses.shape[1], dtype=torch.bool)
    raw = torch.zeros(1, 1, 8, 4)
    raw[..., 0] = 5.0 / 50
    held, _ = route_frame.ego_route_poses(raw, torch.zeros(1, 3), poses, valid)
    back, _ = route_frame.ego_route_poses(raw, torch.zeros(1, 3), poses, valid, relax_steps=2.0)
    torch.testing.assert_close(held[0, 0, :, 1], torch.zeros(8), atol=1e-6, rtol=0)
    assert abs(float(back[0, 0, -1, 1]) * 50 + 3.0) < 0.1 and float(back[0, 0, 0, 1]) * 50 < -1.0
    ego = torch.zeros(1, 3)
    for k in range(3):  # step by step from each reached pose (scene frame)
        step, _ = route_frame.ego_route_poses(raw[:, :, :1], ego, poses, valid, relax_steps=2.0)
        c, s_ = torch.cos(ego[0, 2]), torch.sin(ego[0, 2])
        x, y = ego[0, 0] + c * step[0, 0, 0, 0] - s_ * step[0, 0, 0, 1], ego[0, 1] + s_ * step[0, 0, 0, 0] + c * step[0, 0, 0, 1]
        ego = torch.stack([x, y, ego[0, 2] + step[0, 0, 0, 2]])[None]
        torch.testing.assert_close(ego[0, :2], back[0, 0, k, :2], atol=1e-5, rtol=0)


def test_route_frame_model_rollout_step_is_forwards_first_step():
    """With `ego_route_frame` the planner's per-step pass still equals the full forward's first
    step for every vehicle (the ego's read in the route's frame in both)."""
    from planner_service.model.network import P2DBM

    torch.manual_seed(0)
    model = P2DBM(dataclasses.replace(TINY, ego_route_frame=True, route_in_encoder=True, ego_route_relax_s=1.0)).eval()
    b = to_tensors(featurize(make_episode(5, n_scenes=3, n_vehicles=6, n_lanes=3)))
    assert b["route_mask"].all(-1).any()
    with torch.no_grad():
        p = model(b)
    z = torch.randint(0, TINY.modes, b["veh"].shape[:2], generator=torch.Generator().manual_seed(1))
    step = model.rollout_step(b["veh"], b["veh_mask"], model.encode_context(b), z)
    ai = torch.arange(z.shape[1])[None]
    ref = p.mean[torch.arange(z.shape[0])[:, None], ai, z, 0]
    torch.testing.assert_close(step * b["veh_mask"][..., None], ref * b["veh_mask"][..., None], atol=1e-5, rtol=0)
    plain = P2DBM(dataclasses.replace(TINY, route_in_encoder=True)).eval()
    plain.load_state_dict(model.state_dict())  # the flag adds no parameter
    with torch.no_grad():
        q = plain(b)
    assert torch.equal(q.mean[:, 1:], p.mean[:, 1:])  # the others: the paper's reading
    assert not torch.allclose(q.mean[:, 0], p.mean[:, 0])


def test_route_distance_is_to_the_polyline():
    route = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    pts = np.array([[5.0, 0.0], [5.0, 1.5], [12.0, 5.0], [15.0, 12.0], [-3.0, 4.0]])
    np.testing.assert_allclose(route_distance_m(pts, route), [0.0, 1.5, 2.0, np.hypot(5, 2), 5.0])
    assert route_distance_m(np.zeros((2, 3, 2)), route).shape == (2, 3)


def _junction_scenes():
    """Real SUMO: the ego on the side road of stop_right_turn with the left-turn route
    (variant s_left), the scenes from just before the stop line to entering the junction."""
    from bridge.episode import EpisodeConfig, run_episode
    from planner_service import planners
    from sumo_scenarios import variants

    scenes = []

    class Keep:
        def on_scene(self, sc):
            x, y = sc.ego_world[:2]
            if -12.0 <= y <= -6.0 and sc.seq % 5 == 0:
                scenes.append(sc)

    run_episode(EpisodeConfig("stop_right_turn", 1234, "autopilot", time_limit_s=20.0), planners.make("autopilot"),
                [Keep()], scenario=variants.load("stop_right_turn", "s_left"))
    assert len(scenes) >= 3
    return scenes


def route_follow_shift_m(model, scenes) -> tuple[float, float]:
    """-> (median over scenes of the expected ego endpoint's y with the route minus with the
    mirrored route, share of scenes whose most likely ego mode ends nearer the route it was
    given than the mirrored one, both ways). Ego frame, metres; the given route turns left."""
    def mirror(sc):
        m = dataclasses.replace(sc, route=sc.route.copy())
        m.route[:, 1] *= -1
        m.route[:, 2] *= -1
        return m

    shifts, nearer = [], []
    for sc in scenes:
        ends, routes = [], []
        for s in (sc, mirror(sc)):
            b = to_tensors(featurize([s], model.fc))
            with torch.no_grad():
                p = model(b)
            end = p.mean[0, 0, :, -1, :2].numpy() * model.fc.scale_m  # [K, 2]
            prob = torch.softmax(p.logits[0, 0], -1).numpy()
            ends.append((prob @ end, end[prob.argmax()]))
            routes.append(s.route[s.route_mask, :2].astype(np.float64))
        shifts.append(ends[0][0][1] - ends[1][0][1])
        for (_, ml), own, other in ((ends[0], routes[0], routes[1]), (ends[1], routes[1], routes[0])):
            nearer.append(route_distance_m(ml, own) < route_distance_m(ml, other))
    return float(np.median(shifts)), float(np.mean(nearer))


@pytest.fixture(scope="module")
def junction_scenes():
    return _junction_scenes()


@pytest.mark.integration
@pytest.mark.parametrize("ckpt", [ROUTE_CKPT, MOVED / "cpu_multimodal_routeframe_e10.pt"], ids=["step100", "e10"])
def test_the_route_decides_where_the_trained_ego_modes_go(junction_scenes, ckpt):
    """The route-frame checkpoints (step 100, and the run at the end of its 10 epochs): at the
    stop line of a T junction, the route turning left vs the same route mirrored (turning
    right) moves the expected ego endpoint left by at least MIN_FOLLOW_M, and the most likely
    mode ends nearer its own route in most scenes."""
    scenes = junction_scenes
    model, _ = checkpoint.load(ckpt)
    shift, nearer = route_follow_shift_m(model, scenes)
    assert shift >= MIN_FOLLOW_M and nearer >= 0.75, (shift, nearer)


def test_the_p2dbm_planner_plans_with_a_route_frame_checkpoint(tmp_path):
    """The planner needs no change for the flag: forecast, reactive rollouts (route tokens
    re-selected per rolled-out ego) and the plan are finite, and the plan starts at its mode."""
    from planner_service import planners
    from planner_service.model.config import preset
    from planner_service.model.network import P2DBM
    from fixtures.scenes import synthetic_scene

    p = preset("cpu")
    cfg = dataclasses.replace(p.model, dim=32, heads=2, enc_layers=1, dec_layers=1, route_in_encoder=True,
                              ego_route_frame=True)
    torch.manual_seed(0)
    path = tmp_path / "tiny_route_frame.pt"
    checkpoint.save(path, P2DBM(cfg, dataclasses.replace(p.features, route_points=12, route_stride=2)), {})
    pl = planners.make("p2dbm", checkpoint=path, samples=2, plan_steps=3)
    pl.reset("r", 0)
    s = synthetic_scene(seq=0, vehicles=12, road=300, seed=1)
    assert s.route_mask.any()
    t = pl.plan(s)
    assert np.isfinite([t.x_m, t.y_m, t.yaw_rad, t.speed_mps]).all() and np.isfinite(t.mode_values).all()
    assert np.allclose(t.plan[0, :2], [t.x_m, t.y_m])


def _lane_change_scene(route_y: float):
    """test_p2dbm_decisions' two-lane road (lanes at y = 0 and 3.5) without the stopped car,
    the ego at 10 m/s in the right lane, its route blending into the lane at y = route_y
    within 30 m."""
    from tests.test_p2dbm_decisions import road_scene

    s = road_scene()
    s.vehicles_mask[1] = False
    q = np.arange(0.0, 100.0, 2.0)
    s.route[:], s.route_mask[:] = 0.0, False
    s.route[: len(q), 0], s.route[: len(q), 1], s.route[: len(q), 3] = q, route_y * np.clip(q / 30.0, 0, 1), 3.5
    s.route_mask[: len(q)] = True
    s.goal[:] = (100.0, route_y, 0.0)
    return s


def test_lane_modes_add_the_learned_modes_along_the_own_lane_where_the_route_leaves_it():
    """p2dbm_rf with lane_modes: where the route changes lanes, the search scores the K learned
    modes twice (2K candidates): with the route, whose modes end in the route's lane, and with
    the ego's own lane as their route, whose modes stay in it; where the route keeps the lane,
    the K modes once."""
    from planner_service import planners

    pl = planners.make("p2dbm_rf", samples=2, plan_steps=4, lane_modes=True)
    K = pl.model.cfg.modes
    pl.reset("lanes", 0)
    _, values, plans = pl.search(_lane_change_scene(3.5))
    assert values.shape == (2 * K,) and plans.shape[0] == 2 * K and np.isfinite(values).all()
    route_end, lane_end = plans[:K, -1, 1], plans[K:, -1, 1]  # y at the horizon, metres
    assert np.median(route_end) > 2.0 and np.median(np.abs(lane_end)) < 1.0, (route_end, lane_end)
    pl.reset("lanes", 0)
    _, values, _ = pl.search(_lane_change_scene(0.0))
    assert values.shape == (K,)
