"""SUMO reports INVALID_DOUBLE (-1073741824) as the allowed speed of a vehicle placed off every
lane; the scene must carry the last valid limit instead (it collapsed every ego mode into one)."""
import pytest

import bridge.sumo_world as sw
from bridge.episode import EpisodeConfig, run_episode
from fixtures.services import FixedTarget


def test_sanitize_keeps_last_valid_limit():
    last = {}
    assert sw.sanitize_speed_limit(last, "a", 22.2) == 22.2
    assert sw.sanitize_speed_limit(last, "a", -1073741824.0) == 22.2
    assert sw.sanitize_speed_limit(last, "b", float("nan")) == sw.DEFAULT_SPEED_LIMIT_MPS


@pytest.mark.integration
def test_ego_off_the_lanes_keeps_a_positive_speed_limit(monkeypatch):
    raw, limits = [], []
    real = sw.SumoWorld._speed_limit

    def spy(self, vid, allowed):  # records what SUMO reported for the ego, then the real method
        if vid == sw.EGO_ID:
            raw.append(allowed)
        return real(self, vid, allowed)

    monkeypatch.setattr(sw.SumoWorld, "_speed_limit", spy)

    class Hook:
        def on_scene(self, scene):
            limits.extend(scene.vehicles[scene.vehicles_mask, 6].tolist())

    steer_off = FixedTarget(3.0, 3.0, 0.8, 8.0, name="steer_off")  # aims 45 degrees left until the ego leaves the road
    result = run_episode(EpisodeConfig(scenario="onramp_yield", seed=100, planner="steer_off"), steer_off, hooks=[Hook()])
    assert result.outcome == "offroad"
    assert min(raw) < 0  # SUMO did report the invalid value for the ego before the episode ended
    assert min(limits) > 0
