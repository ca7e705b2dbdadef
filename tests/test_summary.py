"""The benchmark summary (Table I form) and the episode statistics, on hand-made rows and
boxes (no SUMO, no network)."""
import csv
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from bridge.stats import EpisodeStats, box_gaps, box_ttc
from bridge.summary import load_rows, rates_with_se, summarize, summary_markdown
from fixtures import ROOT
from planner_service.wire import empty_scene

FIELDS = ("planner", "scenario", "seed", "outcome", "sim_time_s", "distance_m", "mean_speed_mps", "min_gap_m",
          "conflict_ttc_s", "conflict_gap_m", "latency_ms_p50", "latency_ms_p99", "detail")


def write_csv(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in FIELDS})


def row(planner, scenario, seed, outcome, **kw):
    base = {"planner": planner, "scenario": scenario, "seed": seed, "outcome": outcome, "sim_time_s": 30.0,
            "distance_m": 100.0, "mean_speed_mps": 5.0, "min_gap_m": 2.0, "conflict_ttc_s": 3.0,
            "conflict_gap_m": 4.0, "latency_ms_p50": 1.0, "latency_ms_p99": 2.0}
    return dict(base, **kw)


def test_rates_and_standard_error_across_seeds():
    # seed 0: 2 of 2 success; seed 1: 1 of 2; seed 2: 0 of 2 -> 50 % +- std(100, 50, 0) / sqrt(3)
    rows = [row("p", s, seed, o) for seed, outs in enumerate([("success", "success"), ("success", "crash"),
                                                               ("static", "crash")]) for s, o in zip("ab", outs)]
    for r in rows:
        r["seed"] = int(r["seed"])
    q = rates_with_se(rows)
    assert q["success"][0] == pytest.approx(50.0) and q["success"][1] == pytest.approx(50.0 / math.sqrt(3))
    assert q["crash"][0] == pytest.approx(100 / 3) and q["static"][0] == pytest.approx(100 / 6)
    assert q["other"] == (0.0, 0.0)


def test_summary_from_several_results_dirs_with_the_papers_column(tmp_path):
    write_csv(tmp_path / "autopilot" / "results.csv", [row("autopilot", "x", s, "success") for s in range(4)])
    write_csv(tmp_path / "pdm" / "results.csv", [row("pdm", "x", s, "crash" if s == 0 else "success", min_gap_m=0.0)
                                                for s in range(4)] + [row("pdm", "y", 0, "error")])
    md, png, notes = summarize([tmp_path], tmp_path / "out")
    text = md.read_text()
    assert "| `autopilot` | 4 | 100.0 ± 0.0 |" in text and "85.5 / 1.5 / 13.0 (Autopilot)" in text
    pdm = next(line for line in text.splitlines() if line.startswith("| `pdm` | 5 |"))
    assert pdm.split("|")[-3].strip() == "20.0"  # other = the error episode
    assert "| y | 0 / 0 / 0 | – |" in text  # pdm (listed first): its only y episode is an error; autopilot never ran y
    if png is not None:
        assert png.stat().st_size > 5000
    assert notes == []
    md, _, _ = summarize([tmp_path], tmp_path / "out2", seeds={0, 1})  # a common subset of seeds
    assert "| `autopilot` | 2 |" in md.read_text() and "| `pdm` | 3 |" in md.read_text()


def test_conflict_columns_no_conflict_and_rows_run_before_the_statistic(tmp_path):
    write_csv(tmp_path / "a" / "results.csv", [row("a", "x", s, "success", conflict_ttc_s=t, conflict_gap_m=g)
                                              for s, t, g in ((0, 0.5, 1.0), (1, "inf", "inf"), (2, "inf", "inf"))])
    write_csv(tmp_path / "b" / "results.csv", [row("b", "x", 0, "success", conflict_ttc_s="", conflict_gap_m="")])
    text = summarize([tmp_path], tmp_path / "out")[0].read_text()
    a, b = ([line for line in text.splitlines() if line.startswith(f"| `{p}` |")][1].split("|") for p in "ab")  # statistics
    assert [c.strip() for c in a[5:8]] == ["> 5", "> 5", "33.3 (3)"]  # 2 of 3 without a conflict; 1 below 1 s
    assert [c.strip() for c in b[4:8]] == ["2.00", "–", "–", "–"]  # the closest gap is known, the conflicts not


def test_load_rows_refuses_a_folder_without_results_and_skips_duplicates(tmp_path):
    with pytest.raises(ValueError, match="no results.csv"):
        load_rows([tmp_path / "nothing"])
    write_csv(tmp_path / "a" / "results.csv", [row("p", "x", 0, "success")])
    write_csv(tmp_path / "b" / "results.csv", [row("p", "x", 0, "crash")])
    (tmp_path / "c").mkdir()  # a planner folder still running: no results.csv yet
    rows, notes = load_rows([tmp_path / "a", tmp_path / "b", tmp_path / "c"])
    assert [r["outcome"] for r in rows] == ["success"] and len(notes) == 2 and "skipped" in notes[1]


def test_summarize_cli_bad_folder_is_one_line_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "p2dbm_cli", "summarize", str(tmp_path / "missing")],
                       capture_output=True, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=60)
    assert p.returncode == 2 and "no results.csv" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_box_gaps():
    ego = np.array([0, 0, 0, 4, 2.0])
    others = np.array([[7, 0, 0, 4, 2], [0, 5, 0, 4, 2], [3, 0, 0.3, 4, 2], [5, 3, np.pi / 2, 4, 2]])
    assert np.allclose(box_gaps(ego, others), [3.0, 3.0, 0.0, 2.0])


def test_box_ttc_is_the_time_until_the_boxes_overlap_at_constant_velocity():
    ego = np.array([0, 0, 0, 10.0, 4, 2])
    others = np.array([[14, 0, 0, 5.0, 4, 2],  # 10 m gap, closing at 5 m/s: 2 s
                       [2, 3.5, 0, 2.0, 4, 2],  # overtaken in the next lane, 1.5 m beside: never
                       [20, -20, np.pi / 2, 10.0, 4, 2],  # crossing from the right: contact when the fronts meet
                       [1, 1, 0.5, 0, 4, 2],  # overlapping now: 0
                       [-5, 0, 0, 20.0, 4, 2]])  # behind, 1 m gap, closing at 10 m/s: 0.1 s
    ttc = box_ttc(ego, others)
    assert np.allclose(ttc[[0, 3, 4]], [2.0, 0.0, 0.1]) and ttc[1] == np.inf
    assert 1.6 < ttc[2] < 1.8  # front of ego at 10 t + 2 meets the crosser's side; it reaches y = -1 at 19 - 10 t
    assert box_ttc(ego, others, horizon_s=1.0)[0] == np.inf  # later than the horizon: no conflict


def test_episode_stats_closest_gap_and_conflicts():
    s = empty_scene("t", 0)
    s.vehicles[0] = (0, 0, 0, 10.0, 4, 2, 14)
    s.vehicles[1] = (14, 0, 0, 5.0, 4, 2, 14)  # 10 m gap, closing at 5 m/s: TTC 2 s
    s.vehicles[2] = (-20, 0, 0, 20.0, 4, 2, 14)  # 16 m gap behind, closing at 10 m/s: TTC 1.6 s
    s.vehicles[3] = (0, 5, 0, 10.0, 4, 2, 14)  # beside, 3 m gap, not closing: the closest, no conflict
    s.vehicles_mask[:4] = True
    h = EpisodeStats()
    h.on_scene(s)
    assert h.summary() == {"min_gap_m": 3.0, "conflict_ttc_s": 1.6, "conflict_gap_m": 10.0}
    s.pedestrians[0] = (12, -2, np.pi / 2, 2.0, 0.5, 0.5)  # walks into the ego's path: met at 0.975 s
    s.pedestrians_mask[0] = True
    h.on_scene(s)
    assert h.summary()["conflict_ttc_s"] == 0.975
    assert EpisodeStats().summary() == {"min_gap_m": None, "conflict_ttc_s": None, "conflict_gap_m": None}


def test_eval_finished_only_writes_results_of_the_finished_episodes(tmp_path):
    import json

    ep = tmp_path / "episodes" / "autopilot" / "onramp_yield" / "s0" / "episode.json"
    ep.parent.mkdir(parents=True)
    ep.write_text(json.dumps({"planner": "autopilot", "scenario": "onramp_yield", "seed": 0, "outcome": "crash",
                              "detail": "", "sim_time_s": 3.0, "distance_m": 9.0, "mean_speed_mps": 3.0,
                              "stats": {"min_gap_m": 0.0, "conflict_ttc_s": 0.2, "conflict_gap_m": None},
                              "wall": {}}))
    p = subprocess.run([sys.executable, "-m", "p2dbm_cli", "eval", "--planners", "autopilot", "--scenarios",
                        "onramp_yield", "--seeds", "0,1", "--inproc", "--finished-only", "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=120)
    assert p.returncode == 0, p.stderr
    assert "1 of 2 episodes finished" in p.stdout
    rows, _ = load_rows([tmp_path])
    assert [(r["seed"], r["outcome"], r["conflict_ttc_s"], r["conflict_gap_m"]) for r in rows] == [(0, "crash", 0.2, math.inf)]
