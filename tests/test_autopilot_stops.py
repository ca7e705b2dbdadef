"""The rule-based drivers (`autopilot`, `data_policy`) stop for a red or yellow light on their
route and for a standing queue ahead: on hand-made scenes closed with the bridge's PID stage
(no SUMO), and on the signalised crossing of sumo_scenarios.byo_networks with real SUMO."""
from __future__ import annotations

import math

import numpy as np
import pytest

from planner_service import planners
from planner_service.wire import empty_scene

LIMIT = 13.89  # 50 km/h
L, W = 4.5, 1.8  # the ego's box and every car's
RED, YELLOW, GREEN = (1, 0, 0), (0, 1, 0), (0, 0, 1)


def _scene(ego_x: float, ego_speed: float, lights=(), cars=()):
    """The ego at world x = ego_x (box centre) heading +x on a straight 3.5 m lane at 50 km/h,
    its route straight ahead. lights: (stop line x, y, yaw, state); cars: (x, y, yaw, speed) of
    4.5 x 1.8 m boxes; both in the world frame (the ego frame shifted by ego_x)."""
    s = empty_scene("t", 0)
    s.vehicles[0] = (0, 0, 0, ego_speed, L, W, LIMIT)
    for i, (x, y, yaw, v) in enumerate(cars, start=1):
        s.vehicles[i] = (x - ego_x, y, yaw, v, L, W, LIMIT)
    s.vehicles_mask[: 1 + len(cars)] = True
    for i, (x, y, yaw, state) in enumerate(lights):  # the box over the last 4 m of its lane
        s.lights[i] = (x - ego_x - 2 * math.cos(yaw), y - 2 * math.sin(yaw), yaw, 4.0, 3.5, *state)
    s.lights_mask[: len(lights)] = True
    xs = np.arange(-40.0, 120.0, 4.0)
    s.road[: len(xs), 0], s.road[: len(xs), 3], s.road[: len(xs), 7] = xs, 3.5, LIMIT
    s.road_mask[: len(xs)] = True
    rx = np.arange(1, 51) * 2.0
    s.route[:50, 0], s.route[:50, 3] = rx, 3.5
    s.route_mask[:50] = True
    s.goal[:] = (rx[-1], 0, 0)
    return s


def _drive(name: str, lights=(), cars=(), speed=LIMIT, seconds=20.0):
    """Close the loop on a straight road: the planner's target speed through the bridge's PID
    stage into the kinematic bicycle. Returns the ego's front x per 0.1 s tick [T] (world,
    starting at L/2) and its accelerations while moving [T]."""
    from bridge.ego import EgoParams, EgoState, PIDStage, step_bicycle

    pl, params = planners.make(name), EgoParams()
    pl.reset("t", 100)
    pid, state, x = PIDStage(params), EgoState(0.0, 0.0, 0.0, speed), 0.0
    fronts, accels = [], []
    for _ in range(int(seconds / 0.1)):
        t = pl.plan(_scene(x, state.speed_mps, lights, cars))
        accel, _ = pid.control(state, t.x_m, 0.0, 0.0, t.speed_mps, 0.1)
        nxt = step_bicycle(state, accel, 0.0, 0.1, params)
        x += nxt.x_m - state.x_m
        state = nxt
        fronts.append(x + L / 2)
        accels.append(nxt.accel_mps2 if nxt.speed_mps > 0.5 else 0.0)  # not the PID stage's hold at a stop
    return np.array(fronts), np.array(accels)


@pytest.mark.parametrize("name", ["autopilot", "data_policy"])
def test_rule_drivers_stop_before_a_red_light_and_go_at_green(name):
    line = L / 2 + 45.0  # the stop line 45 m ahead of the ego's front at 50 km/h: a comfortable stop
    front, accel = _drive(name, lights=[(line, 0.0, 0.0, RED)])
    assert front[-1] < line and line - front[-1] < 6.0  # stopped short of the line, as a driver does
    assert front[-1] - front[-20] < 0.2  # and stands
    assert accel.min() > -4.5  # a comfortable stop, not the 7 m/s^2 emergency brake
    free, _ = _drive(name, lights=[(line, 0.0, 0.0, GREEN)], seconds=5.0)
    assert free[-1] > line + 10.0  # green: on at the limit


def test_yellow_stops_when_it_can_stop_comfortably_and_goes_when_too_close():
    pl = planners.make("autopilot")
    far = pl.plan(_scene(0.0, LIMIT, lights=[(L / 2 + 30.0, 0.0, 0.0, YELLOW)])).speed_mps  # 3.2 m/s^2 to stop
    near = pl.plan(_scene(0.0, LIMIT, lights=[(L / 2 + 12.0, 0.0, 0.0, YELLOW)])).speed_mps  # 8 m/s^2 to stop
    late_red = pl.plan(_scene(0.0, LIMIT, lights=[(L / 2 + 10.0, 0.0, 0.0, RED)])).speed_mps  # past stopping even at 7
    red = pl.plan(_scene(0.0, LIMIT, lights=[(L / 2 + 20.0, 0.0, 0.0, RED)])).speed_mps  # 4.8 m/s^2: a firm stop
    assert far < LIMIT - 2.0 and red < LIMIT - 5.0
    assert abs(near - LIMIT) < 0.1 and abs(late_red - LIMIT) < 0.1


def test_lights_of_other_lanes_and_directions_do_not_stop_the_ego():
    pl = planners.make("autopilot")
    others = [(40.0, 3.5, 0.0, RED),  # the next lane's (a turn lane)
              (50.0, 3.5, math.pi, RED),  # the opposite direction's, across the junction
              (45.0, -8.0, math.pi / 2, RED)]  # the cross street's
    assert abs(pl.plan(_scene(0.0, LIMIT, lights=others)).speed_mps - LIMIT) < 0.1
    # two links of the ego's lane on one stop line (straight green, a turn red): the box cannot say which
    # link the route takes, so a green one goes
    both = [(40.0, 0.0, 0.0, RED), (40.0, 0.0, 0.0, GREEN)]
    assert abs(pl.plan(_scene(0.0, LIMIT, lights=both)).speed_mps - LIMIT) < 0.1


@pytest.mark.parametrize("name", ["autopilot", "data_policy"])
def test_rule_drivers_stop_behind_a_standing_queue_in_time(name):
    tail = L / 2 + 45.0  # the queue's last car's rear bumper, 45 m ahead of the ego's front at 50 km/h
    queue = [(tail + L / 2 + k * 7.0, 0.0, 0.0, 0.0) for k in range(3)]
    front, accel = _drive(name, cars=queue)
    assert 0.5 < tail - front.max() < 6.0  # behind the tail (the 1 s look-ahead alone hit it), not far back
    assert accel.min() > -5.0
    # a leader at the ego's speed, or a car parked in the next lane, is no reason to slow down
    pl = planners.make("autopilot")
    t = pl.plan(_scene(0.0, LIMIT, cars=[(25.0, 0.0, 0.0, LIMIT), (30.0, 3.5, 0.0, 0.0)]))
    assert abs(t.speed_mps - LIMIT) < 0.1


# ---- with real SUMO ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    pytest.importorskip("sumolib")
    from sumo_scenarios import byo_networks

    return byo_networks.build("signal_crossing", tmp_path_factory.mktemp("crossing") / "signal_crossing")


class _AtTheLine:
    """Hook: the state of the ego's light (the box facing +x on its lane, west to east) in the
    last scene before the ego's front passed its stop line; the ego's smallest gap (m, front to
    rear bumper) to a car ahead in its lane; how long it stood (s) at most."""

    def __init__(self) -> None:
        self.state, self.last, self.gap_m, self.run_s, self.stood_s = None, None, math.inf, 0.0, 0.0

    def on_scene(self, scene) -> None:
        front = float(scene.vehicles[0, 4]) / 2
        lights = scene.lights[scene.lights_mask]
        mine = lights[(np.abs(lights[:, 1]) < 1.5) & (np.cos(lights[:, 2]) > 0.9)]
        ahead = mine[mine[:, 0] + mine[:, 3] / 2 >= front]
        if len(ahead):
            self.last = "red" if ahead[0, 5] else "yellow" if ahead[0, 6] else "green"
        elif self.last is not None and self.state is None:
            self.state = self.last
        cars = scene.vehicles[1:][scene.vehicles_mask[1:]]
        lane = cars[(np.abs(cars[:, 1]) < 1.5) & (cars[:, 0] > 0)]
        if len(lane):
            self.gap_m = min(self.gap_m, float((lane[:, 0] - lane[:, 4] / 2).min()) - front)
        self.run_s = self.run_s + scene.dt_s if scene.ego_speed_mps <= 1 / 3.6 else 0.0
        self.stood_s = max(self.stood_s, self.run_s)


def _episode(scen, name: str, seed: int, hook):
    from bridge.episode import EpisodeConfig, run_episode

    return run_episode(EpisodeConfig(scenario=scen.name, seed=seed, planner=name), planners.make(name), [hook],
                       scenario=scen)


@pytest.mark.integration
@pytest.mark.parametrize("name", ["autopilot", "data_policy"])
def test_rule_drivers_wait_at_the_red_light_of_a_signal_crossing(crossing, name):
    pytest.importorskip("libsumo")
    from bridge.byo import byo_scenario

    scen = byo_scenario(crossing, "w_in", "e_out", 0.5)  # seeded cross traffic; the ego's light turns red
    hook = _AtTheLine()
    r = _episode(scen, name, 100, hook)
    assert r.outcome == "success", r.detail  # before: it drove through the red at 50 km/h
    assert hook.state == "green", hook.state
    assert hook.stood_s > 6.5  # it waited through the red (a waiting reason, not static)


@pytest.mark.integration
@pytest.mark.parametrize("seed", [100, 101])
def test_the_autopilot_stops_for_a_queue_standing_at_a_red_light(crossing, tmp_path, seed):
    pytest.importorskip("libsumo")
    from bridge.byo import byo_scenario

    # three cars ahead of the ego (which starts at 60 s) reach the red light first and queue there
    rou = tmp_path / "queue.rou.xml"
    rou.write_text('<routes>\n    <route id="we" edges="w_in e_out"/>\n' + "".join(
        f'    <vehicle id="q{i}" depart="{t}" route="we" departSpeed="max"/>\n' for i, t in enumerate((48, 52, 56)))
        + "</routes>\n")
    scen = byo_scenario(crossing, "w_in", "e_out", 0.5, routes=(rou,), time_limit_s=120.0)
    hook = _AtTheLine()
    r = _episode(scen, "autopilot", seed, hook)
    assert r.outcome == "success", r.detail  # before: it hit the queue's tail (seeds 100, 101, 103, 105)
    assert hook.gap_m > 1.0, hook.gap_m
    assert hook.stood_s > 6.5  # it stood behind the queue
    assert hook.state == "green", hook.state
