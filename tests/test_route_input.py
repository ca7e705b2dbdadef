"""The route's path into the model: the encoder flag, old checkpoints, the route-following
metric of `p2dbm forecast-eval`, and (integration) that a trained model's ego modes follow the
route: mirror the route at a T junction and the modes turn the other way."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from planner_service.commands.forecast_eval import route_distance_m
from planner_service.model import checkpoint
from planner_service.model.features import featurize, to_tensors
from tests.synthetic import make_episode
from tests.test_model import TINY

pytestmark = pytest.mark.usefixtures("one_torch_thread")
CKPT_DIR = Path(__file__).resolve().parents[1] / "planner_service" / "checkpoints"
ROUTE_CKPT = CKPT_DIR / "cpu_multimodal_route.pt"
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
    model, meta = checkpoint.load(CKPT_DIR / "cpu_multimodal.pt")
    assert "route_in_encoder" not in meta["model"]
    assert model.cfg.route_in_encoder is False and model.fc.route_points == 4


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


@pytest.mark.integration
@pytest.mark.xfail(strict=True, reason=(
    "not learned yet: the committed cpu_multimodal_route.pt (fine-tuned 520 steps, ~33K samples, from "
    "cpu_multimodal.pt) moves the expected ego endpoint by -0.04 m when the route is mirrored (shipped "
    "cpu_multimodal.pt: -0.003 m; needed: >= 2 m) and its most likely mode ends nearer its own route in 50 % "
    "of scenes (needed: 75 %). Continue the run with `p2dbm train --resume "
    "planner_service/checkpoints/cpu_multimodal_route.pt --data data/collect_route`; strict: a pass fails "
    "until this marker is removed."))
def test_the_route_decides_where_the_trained_ego_modes_go():
    """The route-aware checkpoint: at the stop line of a T junction, the route turning left
    vs the same route mirrored (turning right) moves the expected ego endpoint left by at
    least MIN_FOLLOW_M, and the most likely mode ends nearer its own route in most scenes."""
    scenes = _junction_scenes()
    model, _ = checkpoint.load(ROUTE_CKPT)
    shift, nearer = route_follow_shift_m(model, scenes)
    assert shift >= MIN_FOLLOW_M and nearer >= 0.75, (shift, nearer)
