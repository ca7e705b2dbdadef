"""The benchmark's baseline planners, `pdm` (numpy) and `cvae` (torch), on hand-made and
synthetic scenes (no SUMO, no network)."""
import dataclasses

import numpy as np
import pytest

from fixtures.scenes import synthetic_scene
from planner_service import planners
from planner_service.wire import empty_scene, validate_target

LIMIT = 14.0


def straight_scene(ego_speed=8.0, others=()):
    """The ego at the origin of a straight 3.5 m lane along +x, its route straight ahead.
    others: (x, y, yaw, speed) boxes of 4.5 x 1.8 m, in the ego frame."""
    s = empty_scene("t", 0)
    s.vehicles[0] = (0, 0, 0, ego_speed, 4.5, 1.8, LIMIT)
    for i, (x, y, yaw, v) in enumerate(others, start=1):
        s.vehicles[i] = (x, y, yaw, v, 4.5, 1.8, LIMIT)
    s.vehicles_mask[: 1 + len(others)] = True
    xs = np.arange(-40.0, 120.0, 4.0)
    s.road[: len(xs), 0] = xs
    s.road[: len(xs), 3], s.road[: len(xs), 7] = 3.5, LIMIT
    s.road_mask[: len(xs)] = True
    rx = np.arange(1, 51) * 2.0
    s.route[:50, 0], s.route[:50, 3] = rx, 3.5
    s.route_mask[:50] = True
    s.goal[:] = (rx[-1], 0, 0)
    return s


def test_pdm_free_road_accelerates_along_the_route():
    pl = planners.make("pdm")
    t = pl.plan(straight_scene(8.0))
    validate_target(t)
    assert t.speed_mps > 8.5 and t.x_m > 2.0 and abs(t.y_m) < 0.5
    n = len(pl.cfg.lateral_offsets_m) * (len(pl.cfg.speed_fractions) + 1)
    assert t.mode_values.shape == (n,) and t.mode == int(np.argmax(t.mode_values))
    assert t.plan.shape == (8, 4) and np.all(np.diff(t.plan[:, 0]) > 0)
    tr = pl.last_search  # every proposal for pictures, the chosen one's waypoint on it
    assert tr.plans.shape == (n, 21, 4) and tr.best == t.mode and np.array_equal(tr.values, t.mode_values)
    assert tr.rollouts_xy.shape[2] == len(tr.rollouts_mask) == 1


def test_pdm_brakes_for_a_stopped_car_on_its_path():
    free = planners.make("pdm").plan(straight_scene(10.0))
    t = planners.make("pdm").plan(straight_scene(10.0, others=[(18.0, 0.0, 0.0, 0.0)]))
    assert t.speed_mps < 9.0 < free.speed_mps
    # the chosen profile stops behind the car (its rear bumper at 15.75 m)
    assert t.plan[-1, 0] + 2.25 < 15.75


def test_pdm_yields_to_a_crossing_car_and_never_picks_a_colliding_proposal():
    # a car crossing from the right that the ego at full speed would meet in about 2 s
    s = straight_scene(10.0, others=[(22.0, -20.0, np.pi / 2, 10.0)])
    pl = planners.make("pdm")
    t = pl.plan(s)
    terms = pl.last_terms
    assert not terms["no_collision"].all()  # some proposals collide...
    assert terms["no_collision"][t.mode] or terms["fallback"]  # ...never the chosen one
    assert t.speed_mps < 10.0


def test_pdm_rejects_leaving_the_road():
    pl = planners.make("pdm", lateral_offsets_m="0/4")  # 4 m: outside the only lane
    t = pl.plan(straight_scene(8.0))
    drivable = pl.last_terms["drivable"]
    k = len(pl.cfg.speed_fractions) + 1
    assert drivable[:k].all() and not drivable[k:].any() and t.mode < k


def test_pdm_deterministic_and_finite_on_a_cluttered_scene():
    s = synthetic_scene(vehicles=30, road=400, seed=3)
    a, b = planners.make("pdm").plan(s), planners.make("pdm").plan(s)
    assert np.isfinite([a.x_m, a.y_m, a.yaw_rad, a.speed_mps]).all() and a.speed_mps >= 0
    assert a.x_m == b.x_m and np.array_equal(a.mode_values, b.mode_values)


def test_pdm_bad_option_is_a_clear_value_error():
    with pytest.raises(ValueError, match="pdm"):
        planners.make("pdm", horizon=3)
    with pytest.raises(ValueError, match="speed_fractions"):
        planners.make("pdm", speed_fractions="0/0.5")


# ---- cvae (torch) ----
@pytest.fixture(scope="module")
def tiny_cvae(tmp_path_factory):
    torch = pytest.importorskip("torch")
    from planner_service.model import checkpoint as ckpt
    from planner_service.model.config import preset
    from planner_service.model.network import P2DBM

    p = preset("cpu", variant="cvae")
    cfg = dataclasses.replace(p.model, dim=32, heads=2, enc_layers=1, dec_layers=1, latent=8)
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ck") / "tiny_cvae.pt"
    ckpt.save(path, P2DBM(cfg, p.features), {"note": "random weights for tests"})
    return path


def test_cvae_scores_every_ego_latent_against_shared_futures(tiny_cvae):
    pl = planners.make("cvae", checkpoint=tiny_cvae, ego_latents=4, samples=3, plan_steps=3)
    pl.reset("r", 0)
    s = synthetic_scene(vehicles=12, road=300, seed=1)
    t = pl.plan(s)
    validate_target(t)
    assert t.mode_values.shape == (4,) and t.mode == int(np.argmax(t.mode_values))
    assert t.plan.shape == (8, 4) and np.allclose(t.plan[0, :2], [t.x_m, t.y_m])
    tr = pl.last_search
    assert tr.plans.shape == (4, 8, 4) and tr.best == t.mode and np.array_equal(tr.plans[t.mode], t.plan)
    assert tr.rollouts_xy.shape[:2] == (3, 4) and tr.rollouts_xy.shape[2] == len(tr.rollouts_mask)  # [N, T+1, A, 2]
    pl2 = planners.make("cvae", checkpoint=tiny_cvae, ego_latents=4, samples=3, plan_steps=3)
    pl2.reset("r", 0)
    assert np.array_equal(pl2.plan(s).mode_values, t.mode_values)  # seeded by reset


def test_cvae_when_every_rollout_collides_at_once(tiny_cvae):
    """A standing 'pedestrian' box 400 m wide around the ego: every rollout collides in its
    first step, and the rest of the search has no rollout left to run (it once failed on an
    empty batch, over Zenoh)."""
    pl = planners.make("cvae", checkpoint=tiny_cvae, ego_latents=4, samples=3, plan_steps=3)
    pl.reset("r", 0)
    s = straight_scene()
    s.pedestrians[0] = (0, 0, 0, 0, 400, 400)
    s.pedestrians_mask[0] = True
    t = pl.plan(s)
    validate_target(t)
    assert t.mode_values.shape == (4,) and np.all(t.mode_values <= -pl.reward.collision + 1.0)
    assert pl.last_search.rollouts_xy.shape[:2] == (3, 4)  # every step still drawn: [N, T+1, A, 2]


def test_cvae_follows_its_held_plan_between_replans(tiny_cvae):
    pl = planners.make("cvae", checkpoint=tiny_cvae, ego_latents=4, samples=3, plan_steps=3, replan_every=5)
    pl.reset("r", 0)
    s = straight_scene()
    first = pl.plan(s)
    s.seq = 1
    held = pl.plan(s)  # p2dbm's held plan: no search, the same mode and values
    assert pl.last_search.seq == 0 and held.mode == first.mode
    assert np.array_equal(held.mode_values, first.mode_values)
    s.seq = 5
    pl.plan(s)
    assert pl.last_search.seq == 5


def test_cvae_refuses_a_multimodal_checkpoint(tmp_path):
    torch = pytest.importorskip("torch")
    from planner_service.model import checkpoint as ckpt
    from planner_service.model.config import preset
    from planner_service.model.network import P2DBM

    p = preset("cpu")
    cfg = dataclasses.replace(p.model, dim=32, heads=2, enc_layers=1, dec_layers=1)
    torch.manual_seed(0)
    ckpt.save(tmp_path / "mm.pt", P2DBM(cfg, p.features), {})
    with pytest.raises(ValueError, match="cvae checkpoint"):
        planners.make("cvae", checkpoint=tmp_path / "mm.pt")


def _route_scene(route_xy: np.ndarray, ego_speed: float, limit: float):
    """The ego at the origin heading +x at ego_speed on a lane limited to `limit`; its route the
    given ego-frame points (2 m apart), no other road user."""
    s = empty_scene("t", 0)
    s.vehicles[0] = (0, 0, 0, ego_speed, 4.5, 1.8, limit)
    s.vehicles_mask[0] = True
    n = min(len(route_xy), 50)
    d = np.diff(route_xy, axis=0, append=2 * route_xy[-1:] - route_xy[-2:-1])  # heading of each point's segment
    s.route[:n, :2], s.route[:n, 2], s.route[:n, 3] = route_xy[:n], np.arctan2(d[:n, 1], d[:n, 0]), 3.5
    s.route_mask[:n] = True
    s.goal[:] = (*route_xy[n - 1], 0)
    return s


def _polyline(points, step_m=2.0):
    from bridge.roadmap import resample

    return resample(np.asarray(points, float), step_m)[0][1:]


@pytest.mark.parametrize("name", ["autopilot", "data_policy"])
def test_rule_drivers_hold_a_motorway_limit_through_shape_kinks_and_lane_steps(name):
    limit = 33.33  # 120 km/h
    kinked = _polyline([(0, 0), (40, 0), (140, 100 * np.tan(np.radians(6)))])  # a 6 degree vertex 40 m ahead
    stepped = _polyline([(0, 0), (30, 0), (31.5, 5.0), (140, 5.0)])  # the route's sideways step onto the next lane
    arc = np.stack([50 * np.sin(np.arange(1, 51) * 2 / 50), 50 - 50 * np.cos(np.arange(1, 51) * 2 / 50)], 1)
    pl = planners.make(name)
    pl.reset("t", 100)
    for route in (kinked, stepped):  # the cap per 2 m route point gave 7.6 and 2.2 m/s here
        assert abs(pl.plan(_route_scene(route, 30.0, limit)).speed_mps - limit) < 0.5  # data_policy: small noise
    curve = pl.plan(_route_scene(arc, 30.0, limit)).speed_mps  # a real 50 m radius curve still caps the speed
    assert curve < np.sqrt(3.0 * 50) + 1.0
