"""Training-data collection (bridge/collect.py) with real SUMO: an episode that cannot start
is kept as an empty file and says why."""
from __future__ import annotations

from bridge.collect import CollectJob, collect_job, count_scenes


def test_an_episode_that_cannot_start_says_why(tmp_path):
    """onramp_short's `main_left` variant at seed 2000: the ego's start position stays blocked
    (the collection of data/collect_route met it); the file is written, empty, and the
    worker returns SumoError's message."""
    job = CollectJob("autopilot", "onramp_short", 2000, tmp_path / "onramp_short@main_left__s2000.scenes", "main_left")
    name, n, outcome, why = collect_job(job)
    assert (name, n, outcome) == (job.path.name, 0, "error")
    assert "could not be inserted" in why
    assert count_scenes(job.path) == 0
