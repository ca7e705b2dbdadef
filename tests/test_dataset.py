"""Dataset: futures in each vehicle's own frame, masks for vehicles that leave, the store."""
from __future__ import annotations

import numpy as np
import pytest

from fixtures.scenes import make_episode, write_collection
from planner_service.data.episodes import DataError, episode_samples, futures, read_episode
from planner_service.data.store import Store, ensure_store
from planner_service.model.config import FeatureConfig
from planner_service.model.features import featurize_scene

FC = FeatureConfig()


def test_futures_follow_each_vehicle_in_its_own_frame():
    eps = make_episode(7, n_scenes=12, n_vehicles=6)
    feats = featurize_scene(eps[0], FC)
    fut, mask = futures(eps, 0, feats["veh_ids"], FC)
    t = np.arange(1, 9) * 0.5
    for a in np.flatnonzero(feats["veh_ids"] >= 0):
        v = feats["veh"][a, 3] * 50
        m = mask[a]
        if not m.any():
            continue
        dist = np.hypot(fut[a, m, 0], fut[a, m, 1]) * 50
        np.testing.assert_allclose(dist, v * t[m], atol=0.6)  # constant speed along the lane (0.5 m grid)
        assert (fut[a, m, 0] > 0).all()  # forward in its own frame, whatever its heading
        assert np.abs(fut[a, m, 1]).max() * 50 < 0.1 * v * 4 + 0.5  # lanes curve gently
        np.testing.assert_allclose(fut[a, m, 3], 0.0, atol=1e-6)  # constant speed
    assert mask[0].all()  # the ego is in every scene


def test_vehicles_that_leave_are_masked():
    eps = make_episode(11, n_scenes=12, n_vehicles=10)
    feats = featurize_scene(eps[0], FC)
    fut, mask = futures(eps, 0, feats["veh_ids"], FC)
    present = [{int(v) for v, m in zip(s.vehicle_ids, s.vehicles_mask) if m} for s in eps[1:9]]
    for a, vid in enumerate(feats["veh_ids"]):
        expect = [vid >= 0 and int(vid) in p for p in present]
        assert mask[a].tolist() == expect
    assert not mask.all(1)[feats["veh_ids"] >= 0].all(), "fixture should have a vehicle that leaves"


def test_end_of_episode_windows_are_masked():
    eps = make_episode(7, n_scenes=6)
    samples = list(episode_samples(eps, FC))
    assert len(samples) == 5  # the last scene has no future at all
    assert samples[-1]["fut_mask"][0].tolist() == [True] + [False] * 7


def test_store_round_trip_and_reuse(tmp_path):
    root = write_collection(tmp_path / "c", range(0, 3), range(50, 52), n_scenes=10)
    sdir = ensure_store(root, FC, progress=False)
    stamp = (sdir / "meta.json").stat().st_mtime_ns
    assert ensure_store(root, FC, progress=False) == sdir and (sdir / "meta.json").stat().st_mtime_ns == stamp
    tr = Store(sdir, "train")
    eps = read_episode(sorted((root / "train").glob("*.scenes"))[0])
    first = next(episode_samples(eps, FC))
    b = tr.batch(np.array([0]))
    assert len(tr) == 27 and set(b) == set(first)
    for k, v in first.items():
        np.testing.assert_array_equal(b[k][0], v)
    assert sum(len(x["veh"]) for x in tr.batches(8)) == len(tr)


def test_missing_collection_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="p2dbm collect"):
        ensure_store(tmp_path / "nope", FC, progress=False)
