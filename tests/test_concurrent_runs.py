"""Many runs on one machine, the default topology and spawning: three `p2dbm run --planner
autopilot` share the planner the first one spawned; the first one ends while the others still
use it, the planner is then killed, and every run still finishes with its own outcome (the two
left start planners of their own: a failover each, counted). Every spawned planner stops once
its last user is gone."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from bridge.client import Discovery, query_info
from fixtures import ROOT
from fixtures.services import free_slots, wait_until
from planner_service import transport

pytestmark = pytest.mark.integration
pytest.importorskip("libsumo")




def test_concurrent_runs_keep_their_planner_and_fail_over_to_their_own(tmp_path, monkeypatch):
    base = free_slots()
    monkeypatch.setenv(transport.LOCAL_PORT_ENV, str(base))
    ns = f"c{base}"
    env = dict(os.environ, PYTHONPATH=str(ROOT))

    def run(name: str, scenario: str, seed: int, limit_s: float) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "p2dbm_cli", "run", "--planner", "autopilot", "--scenario", scenario,
               "--seed", str(seed), "--time-limit", str(limit_s), "--realtime", "--namespace", ns,
               "--out", str(tmp_path / name)]
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)

    session, _ = transport.open_session()
    discovery = Discovery(session, ns)
    procs: dict[str, subprocess.Popen] = {}
    try:
        procs["a"] = run("a", "onramp_short", 0, 10)  # realtime: its episode lasts 10 s of wall time at least
        wait_until(lambda: discovery.instances("autopilot"), 120.0, "the planner the first run spawns")
        first = discovery.instances("autopilot")[0]
        procs["b"] = run("b", "onramp_yield", 3, 16)
        procs["c"] = run("c", "onramp_short", 5, 16)
        out_a, err_a = procs["a"].communicate(timeout=300)
        assert procs["a"].returncode == 0, err_a
        assert first in discovery.instances("autopilot"), "the planner stopped with the run that spawned it"
        os.kill(query_info(session, ns, "autopilot", first)["pid"], signal.SIGKILL)  # and now it crashes
        results = {"a": (out_a, err_a)} | {k: procs[k].communicate(timeout=300) for k in ("b", "c")}
        for k, (out, err) in results.items():
            assert procs[k].returncode == 0, (k, err)
            assert "Traceback" not in err
        eps = {k: json.loads((tmp_path / k / "episode.json").read_text()) for k in procs}
        assert {k: e["outcome"] for k, e in eps.items() if e["outcome"] == "planner_unavailable"} == {}
        stats = {k: e["wall"]["planner_stats"] for k, e in eps.items()}
        assert stats["a"]["spawned_planner"] and stats["a"]["instances_used"] == [first]
        for k in ("b", "c"):  # found the first run's planner, kept it after that run ended, then started their own
            assert stats[k]["instances_used"][0] == first, stats[k]
            assert stats[k]["failovers"] >= 1 and stats[k]["respawns"] == 1 and stats[k]["spawned_planner"], stats[k]
        # nobody uses the name any more: every spawned planner stops by itself
        wait_until(lambda: not discovery.instances("autopilot"), 60.0, "the spawned planners to stop")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
        discovery.close()
        transport.close_session(session)
