"""`p2dbm run` over Zenoh, end to end with real SUMO: bridge and a spawned planner service in
separate processes give the same episode as --inproc; --record then `p2dbm replay` is exact."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from fixtures import ROOT
from planner_service import transport

pytestmark = pytest.mark.integration
pytest.importorskip("libsumo")


def _p2dbm(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "p2dbm_cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))


def test_zenoh_episode_equals_inproc_and_replay_is_exact(tmp_path):
    common = ["run", "--scenario", "onramp_short", "--seed", "0", "--planner", "autopilot", "--time-limit", "8"]
    inproc = _p2dbm(*common, "--inproc", "--out", str(tmp_path / "inproc"))
    assert inproc.returncode == 0, inproc.stderr
    port = transport.free_port()
    remote = _p2dbm(*common, "--out", str(tmp_path / "zenoh"), "--listen", f"tcp/127.0.0.1:{port}",
                    "--namespace", f"t{port}", "--record", str(tmp_path / "run.mcap"))
    assert remote.returncode == 0, remote.stderr
    a = json.loads((tmp_path / "inproc" / "episode.json").read_text())
    b = json.loads((tmp_path / "zenoh" / "episode.json").read_text())
    for k in ("outcome", "detail", "ticks", "sim_time_s", "distance_m", "mean_speed_mps"):
        assert a[k] == b[k], k
    stats = b["wall"]["planner_stats"]
    assert stats["transport"] == "zenoh" and stats["spawned_planner"] and stats["requests"] == b["ticks"]
    assert b["config"]["planner"]["instance"] == stats["instances_used"][0]
    rep = _p2dbm("replay", str(tmp_path / "run.mcap"), "--planner", "autopilot", "--json")
    assert rep.returncode == 0, rep.stdout + rep.stderr
    report = json.loads(rep.stdout)
    assert report["compared"] == b["ticks"] and report["differing"] == 0


def test_no_spawn_refuses_in_one_line(tmp_path):
    port = transport.free_port()
    out = _p2dbm("run", "--scenario", "onramp_short", "--planner", "autopilot", "--no-spawn", "--discover-s", "0.2",
                 "--listen", f"tcp/127.0.0.1:{port}", "--namespace", f"t{port}", "--out", str(tmp_path / "x"))
    assert out.returncode == 2 and "no planner 'autopilot' alive" in out.stderr and "Traceback" not in out.stderr


def test_planner_killed_mid_episode_ends_planner_unavailable_exit_3(tmp_path):
    import socket

    from fixtures.services import serve, wait_until

    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    port = transport.free_port()
    ns = f"t{port}"
    log = tmp_path / "planned.txt"
    cmd = [sys.executable, "-m", "p2dbm_cli", "run", "--scenario", "onramp_short", "--planner", "echo",
           "--no-spawn", "--discover-s", "60", "--timeout-s", "600", "--listen", f"tcp/127.0.0.1:{port}",
           "--namespace", ns, "--out", str(tmp_path / "x")]
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                           env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        wait_until(listening, 60.0, "the bridge to listen (the planner connects to it as a client)")
        with serve(port, ns, env={"ECHO_DELAY_S": "0.05", "ECHO_LOG": str(log)}) as planner:
            wait_until(lambda: log.exists() and len(log.read_text().split()) >= 5, 60.0, "5 planned ticks")
            assert run.poll() is None
            planner.kill()
            out, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 3, err
    result = json.loads((tmp_path / "x" / "episode.json").read_text())
    # ended by the lost liveliness token: the 600 s hang timeout is far beyond communicate's 60 s;
    # how fast ("within 2 s") is measured by benchmarks/bench_failover.py, not asserted on a loaded machine
    assert result["outcome"] == "planner_unavailable" and "no alive planner 'echo'" in result["detail"]
    assert "Traceback" not in err
