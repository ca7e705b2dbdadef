"""MCAP recording (one channel per message kind, schema names, timestamps) and replay."""
from __future__ import annotations

import os
import subprocess
import sys

from bridge.commands.replay import replay
from bridge.recording import McapRecorder, read_recording
from fixtures import ROOT
from fixtures.scenes import synthetic_scene
from planner_service import planners


def _record(path, n=12):
    rec = McapRecorder(path)
    p = planners.make("autopilot")
    p.reset("rec-run", 0)
    rec.on_start("rec-run", "synthetic", 0, {"planner": {"planner": "autopilot"}})
    for seq in range(n):
        s = synthetic_scene("rec-run", seq=seq, seed=seq)
        rec.on_scene(s)
        rec.on_target(s, p.plan(s))
    rec.on_end({"run_id": "rec-run", "outcome": "timeout"})


def test_channels_schemas_and_timestamps(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    _record(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        chans = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name) for c in summary.channels.values()}
        assert chans == {"/scene": ("msgpack", "scene/1"), "/target": ("msgpack", "target/1"),
                         "/outcome": ("json", "outcome")}
        msgs = list(reader.iter_messages(topics=["/scene"]))
        assert [m.publish_time for _, _, m in msgs] == [int(round(seq * 0.1 * 1e9)) for seq in range(12)]
        assert all(m.log_time > 1_600_000_000 * 10**9 for _, _, m in msgs)
        meta = list(reader.iter_metadata())
        assert meta[0].name == "run" and meta[0].metadata["run_id"] == "rec-run"
    kinds = [k for k, _ in read_recording(path)]
    assert kinds.count("scene") == kinds.count("target") == 12 and kinds[-1] == "outcome"


def test_replay_same_planner_is_exact_and_another_differs(tmp_path):
    path = tmp_path / "run.mcap"
    _record(path)
    same = replay(str(path), "autopilot")
    assert same["compared"] == 12 and same["differing"] == 0 and set(same["max_abs"].values()) == {0.0}
    other = replay(str(path), "data_policy")
    assert other["differing"] > 0 and max(other["max_abs"].values()) > 0


def test_replay_cli_exit_codes(tmp_path):
    path = tmp_path / "run.mcap"
    _record(path, n=3)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    ok = subprocess.run([sys.executable, "-m", "p2dbm_cli", "replay", str(path), "--planner", "autopilot"],
                        capture_output=True, text=True, env=env, timeout=60)
    assert ok.returncode == 0 and "0 differ" in ok.stdout, ok.stderr
    missing = subprocess.run([sys.executable, "-m", "p2dbm_cli", "replay", str(tmp_path / "nope.mcap"),
                              "--planner", "autopilot"], capture_output=True, text=True, env=env, timeout=60)
    assert missing.returncode == 2 and "not found" in missing.stderr and "Traceback" not in missing.stderr
