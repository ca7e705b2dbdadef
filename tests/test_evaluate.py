"""The grid runner survives a worker process that dies (as after a SUMO segfault): only the
episode that killed it is recorded as an error, the others still run. Real processes."""
import os

import bridge.evaluate as ev


def dying_job(job):  # runs in the spawned workers (imported from this module)
    if job.seed == 1:
        os._exit(1)
    from bridge.episode import write_episode

    r = {"scenario": job.scenario, "seed": job.seed, "planner": job.planner, "outcome": "success", "detail": "",
         "sim_time_s": 1.0, "distance_m": 1.0, "mean_speed_mps": 1.0, "wall": {}}
    write_episode(r, job.path.parent)
    return r


def test_dead_worker_marks_only_its_episode(tmp_path, monkeypatch):
    monkeypatch.setattr(ev, "run_job", dying_job)
    jobs = [ev.Job("autopilot", "onramp_yield", s, tmp_path) for s in range(4)]
    res = ev.run_grid(jobs, 2, progress=False)
    assert sorted((r["seed"], r["outcome"]) for r in res) == [(0, "success"), (1, "error"), (2, "success"), (3, "success")]
    assert "worker process died" in next(r for r in res if r["seed"] == 1)["detail"]


def test_no_feedforward_reaches_the_pid_stage(tmp_path):
    """`p2dbm eval --no-feedforward` (the ablation): the PID stage ignores the plan's speed
    profile, episode.json says so, and a planner that sends plans drives differently. Real SUMO."""
    runs = {ff: ev.episode(ev.Job("pdm", "onramp_short", 100, tmp_path, time_limit_s=6.0, feedforward=ff))
            for ff in (True, False)}
    for ff, r in runs.items():
        assert r["config"]["ego"]["accel_feedforward"] is ff
    assert runs[True]["distance_m"] != runs[False]["distance_m"]
