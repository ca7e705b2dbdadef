"""No process is a single point of failure (real processes, real SUMO, real Zenoh on loopback).

The default local topology: every process takes a slot port and links to all the others.
Two `p2dbm serve` instances of one name, the first one holding slot 0 (what used to be the
hub); a `p2dbm run --no-spawn` uses one of them; we SIGKILL or SIGSTOP the one it uses at a
tick in mid-episode. The run fails over (its lockstep episode equals the in-process one),
a `p2dbm planners` started after the fault lists the survivor, and every process ends.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from fixtures import ROOT
from fixtures.scenes import synthetic_scene
from fixtures.services import free_slots, open_hub, serve, wait_until
from planner_service import transport, wire

pytestmark = pytest.mark.integration
pytest.importorskip("libsumo")

SCENARIO, SEED, LIMIT_S = "onramp_yield", 0, "12"
HANG_S = "600"
"""The runs' hang timeout (--timeout-s), far beyond the tests' waits (60 s): a fault noticed within
them was noticed by the lost token or the link lease, not by the timeout. How fast: bench_failover."""
RUN_ID = f"{SCENARIO}-s{SEED}-fo"
COMPARED = ("outcome", "detail", "ticks", "sim_time_s", "distance_m", "mean_speed_mps")




@pytest.fixture
def slots(monkeypatch):
    base = free_slots()
    monkeypatch.setenv(transport.LOCAL_PORT_ENV, str(base))
    return base


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT))


def _p2dbm(*args: str) -> list[str]:
    return [sys.executable, "-m", "p2dbm_cli", *args]


@contextlib.contextmanager
def _serve(instance: str, ns: str):
    proc = subprocess.Popen(_p2dbm("serve", "--planner", "autopilot", "--name", "fo", "--instance", instance,
                                   "--namespace", ns), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=_env(), cwd=ROOT, start_new_session=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
        proc.wait(10)


class _Ticks:
    """The run's published scenes, seen from a separate session (the monitor stream)."""

    def __init__(self, session, ns: str):
        self.seq = -1
        self.event = threading.Event()
        self._sub = session.declare_subscriber(wire.sim_pattern(ns, "*", "scene"), self._on)

    def _on(self, sample) -> None:
        self.seq = max(self.seq, wire.decode_scene(sample.payload.to_bytes()).seq)
        if self.seq >= 30:
            self.event.set()

    def close(self) -> None:
        self._sub.undeclare()


def _client_of_slot_0(port: int):
    """A client session of slot 0, once the first `p2dbm serve` listens there (its start-up on a
    loaded machine may take longer than a client's connect timeout)."""
    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    wait_until(listening, 60.0, f"a planner service to listen on slot 0 ({port})")
    session, _ = transport.open_session(connect=[f"tcp/127.0.0.1:{port}"])
    return session


def _wait_instances(discovery, n: int, timeout_s: float = 30.0) -> list[str]:
    t0 = time.monotonic()
    while len(discovery.instances("fo")) < n and time.monotonic() - t0 < timeout_s:
        time.sleep(0.02)
    return discovery.instances("fo")


@pytest.fixture(scope="module")
def inproc(tmp_path_factory):
    out = tmp_path_factory.mktemp("inproc")
    subprocess.run(_p2dbm("run", "--scenario", SCENARIO, "--seed", str(SEED), "--planner", "autopilot",
                          "--time-limit", LIMIT_S, "--inproc", "--quiet", "--out", str(out)),
                   check=True, capture_output=True, env=_env(), cwd=ROOT, timeout=120)
    return json.loads((out / "episode.json").read_text())


@pytest.mark.parametrize("victim", ["hub_holder", "other"])
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["SIGKILL", "SIGSTOP"])
def test_any_planner_process_may_die_or_hang(slots, tmp_path, inproc, victim, sig):
    from bridge.client import Discovery

    ns = f"t{slots}"
    used = ["a", "b"][sum(map(ord, RUN_ID)) % 2]  # the instance the run picks (sorted ids, stable per run)
    spare = ({"a", "b"} - {used}).pop()
    first, second = (used, spare) if victim == "hub_holder" else (spare, used)
    with _serve(first, ns) as p_first:
        session = _client_of_slot_0(slots)
        discovery = Discovery(session, ns)
        ticks = None
        try:
            assert _wait_instances(discovery, 1) == [first]
            with _serve(second, ns) as p_second:
                assert sorted(_wait_instances(discovery, 2)) == ["a", "b"]
                procs = {first: p_first, second: p_second}
                ticks = _Ticks(session, ns)
                run = subprocess.Popen(_p2dbm("run", "--scenario", SCENARIO, "--seed", str(SEED), "--planner", "fo",
                                              "--no-spawn", "--time-limit", LIMIT_S, "--timeout-s", HANG_S,
                                              "--namespace", ns, "--quiet", "--out", str(tmp_path / "run")),
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
                try:
                    assert ticks.event.wait(60), f"the run never reached tick 30 (seen {ticks.seq})"
                    procs[used].send_signal(sig)
                    listed = subprocess.run(_p2dbm("planners", "--namespace", ns, "--json"), capture_output=True,
                                            text=True, env=_env(), cwd=ROOT, timeout=30)
                    out, err = run.communicate(timeout=60)
                finally:
                    if run.poll() is None:
                        run.kill()
                assert listed.returncode == 0, listed.stderr
                alive = [json.loads(ln)["instance"] for ln in listed.stdout.splitlines()]
                assert alive == [spare], alive
                assert run.returncode == 0, err
                assert "Traceback" not in err
        finally:
            if ticks is not None:
                ticks.close()
            discovery.close()
            transport.close_session(session)
    result = json.loads((tmp_path / "run" / "episode.json").read_text())
    assert {k: result[k] for k in COMPARED} == {k: inproc[k] for k in COMPARED}  # lockstep: the same episode
    stats = result["wall"]["planner_stats"]
    assert stats["failovers"] == 1 and stats["instances_used"] == [used, spare]
    assert stats["timeout_s"] == float(HANG_S)  # so the failover within communicate's 60 s was not the timeout's
    assert result["config"]["planner"]["instance"] == spare  # the instance that finished the episode


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["SIGKILL", "SIGSTOP"])
def test_the_only_planner_hub_holder_fails_planner_unavailable_exit_3(slots, tmp_path, sig):
    """The issue's reproduction: `p2dbm serve` first (slot 0), a --no-spawn run, then the
    planner dies or hangs mid-episode: exit 3 with episode.json, one stderr line, before the
    hang timeout (HANG_S) could have ended it."""
    from bridge.client import Discovery

    ns = f"t{slots}"
    with _serve("only", ns) as proc:
        session = _client_of_slot_0(slots)
        discovery = Discovery(session, ns)
        ticks = _Ticks(session, ns)
        try:
            assert _wait_instances(discovery, 1) == ["only"]
            run = subprocess.Popen(_p2dbm("run", "--scenario", SCENARIO, "--planner", "fo", "--no-spawn",
                                          "--timeout-s", HANG_S, "--namespace", ns, "--out", str(tmp_path / "run")),
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
            try:
                assert ticks.event.wait(60), f"the run never reached tick 30 (seen {ticks.seq})"
                proc.send_signal(sig)
                out, err = run.communicate(timeout=60)  # the process ended (bounded close)
            finally:
                if run.poll() is None:
                    run.kill()
        finally:
            ticks.close()
            discovery.close()
            transport.close_session(session)
    path = tmp_path / "run" / "episode.json"
    assert run.returncode == 3, err
    result = json.loads(path.read_text())
    assert result["outcome"] == "planner_unavailable" and "no alive planner 'fo'" in result["detail"]
    assert result["wall"]["planner_stats"]["timeout_s"] == float(HANG_S)  # the lost token's doing, not the timeout's
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("p2dbm run: planner unavailable") and "Traceback" not in err
    assert "planner unavailable" not in out


def test_serve_then_run_finds_the_alive_planner_every_time(slots, tmp_path):
    """The discovery race: a run right after `p2dbm serve` came up must use it, never try to
    spawn the name (which is not a registered planner) and fail."""
    ns = f"t{slots}"
    for i in range(6):
        with subprocess.Popen(_p2dbm("serve", "--planner", "autopilot", "--name", "barsap", "--namespace", ns),
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              env=_env(), cwd=ROOT, start_new_session=True) as serve:
            try:
                listed = ""
                t0 = time.monotonic()
                while "barsap" not in listed and time.monotonic() - t0 < 30:
                    listed = subprocess.run(_p2dbm("planners", "--namespace", ns), capture_output=True, text=True,
                                            env=_env(), cwd=ROOT, timeout=30).stdout
                run = subprocess.run(_p2dbm("run", "--scenario", "cross_to_exit", "--planner", "barsap",
                                            "--time-limit", "1", "--namespace", ns, "--out", str(tmp_path / str(i))),
                                     capture_output=True, text=True, env=_env(), cwd=ROOT, timeout=60)
                assert run.returncode == 0, (i, run.stderr)
                result = json.loads((tmp_path / str(i) / "episode.json").read_text())
                assert not result["wall"]["planner_stats"]["spawned_planner"]
            finally:
                serve.terminate()
                serve.wait(10)


def test_first_reply_of_a_run_has_its_own_timeout():
    """A planner still warming up: its first answer may take longer than --timeout-s (up to
    --first-timeout-s) without counting as a hang; later answers may not."""
    from bridge.client import Discovery, PlannerUnavailable, RemotePlanner

    port = transport.free_port()
    ns = f"t{port}"
    session = open_hub(port)
    discovery = Discovery(session, ns)
    try:
        with serve(port, ns, env={"ECHO_DELAY_S": "0.6"}):
            assert discovery.wait_for("echo", 30.0)
            p = RemotePlanner(session, discovery, "echo", ns, timeout_s=0.3, first_timeout_s=10.0)
            p.reset("run-1", 0)
            assert p.plan(synthetic_scene("run-1", seq=0, vehicles=5, road=10)).seq == 0
            with pytest.raises(PlannerUnavailable, match="unresponsive"):
                p.plan(synthetic_scene("run-1", seq=1, vehicles=5, road=10))
            p.close()
    finally:
        discovery.close()
        transport.close_session(session)
