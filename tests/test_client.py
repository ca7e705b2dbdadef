"""The bridge's client against real `p2dbm serve` processes: kill, hang, failover, realtime, spawn."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest

from bridge.client import Discovery, PlannerUnavailable, RemotePlanner, find_or_spawn
from fixtures import ROOT
from fixtures.scenes import synthetic_scene
from fixtures.services import open_hub, raised_within, serve, wait_until
from planner_service import transport, wire

pytestmark = pytest.mark.integration
PATIENCE_S = 60.0
"""How long a test waits for an event before it fails (generous: a loaded machine is slow, a
broken behaviour never gets there); how fast each event comes is measured by
benchmarks/bench_failover.py."""
HANG_S = 600.0
"""A hang timeout beyond PATIENCE_S: an event inside the patience was not the timeout's doing."""


@pytest.fixture
def hub():
    port = transport.free_port()
    session = open_hub(port)
    ns = f"t{port}"
    discovery = Discovery(session, ns)
    yield session, port, ns, discovery
    discovery.close()
    session.close()


def _remote(hub, name="echo", **kw) -> RemotePlanner:
    session, _, ns, discovery = hub
    assert discovery.wait_for(name, 15.0), f"{name} never came up"
    p = RemotePlanner(session, discovery, name, ns, **kw)
    p.reset("run-1", 0)
    return p


def _scene(seq: int) -> wire.Scene:
    return synthetic_scene("run-1", seq=seq, vehicles=10, road=100)


def test_killed_service_mid_episode_ends_on_its_lost_token(hub):
    """SIGKILL during a request: the episode ends with PlannerUnavailable, and only the lost
    liveliness token can have ended it (the hang timeout is HANG_S, beyond the test's patience)."""
    with serve(hub[1], hub[2], env={"ECHO_DELAY_S": "0.3"}) as proc:
        p = _remote(hub, timeout_s=HANG_S)
        assert p.plan(_scene(0)).seq == 0
        threading.Timer(0.1, proc.kill).start()

        def episode() -> None:
            for seq in range(1, 100):
                p.plan(_scene(seq))

        err = raised_within(episode, PATIENCE_S, "the killed service to be noticed")
        assert isinstance(err, PlannerUnavailable) and "no alive planner 'echo'" in str(err), err
        p.close()


def test_hung_service_times_out(hub):
    with serve(hub[1], hub[2], env={"ECHO_HANG_AFTER": "2"}):
        p = _remote(hub, timeout_s=0.5)
        p.plan(_scene(0))
        p.plan(_scene(1))
        t0 = time.monotonic()
        err = raised_within(lambda: p.plan(_scene(2)), PATIENCE_S, "the 0.5 s timeout to end the request")
        assert isinstance(err, PlannerUnavailable) and "unresponsive" in str(err), err
        assert time.monotonic() - t0 >= 0.45  # it waited out the timeout (a lower bound: load only lengthens it)
        p.close()


def test_two_instances_fail_over_then_unavailable(hub):
    session, port, ns, discovery = hub
    with serve(port, ns, extra=("--instance", "a")) as a, serve(port, ns, extra=("--instance", "b")) as b:
        wait_until(lambda: len(discovery.instances("echo")) == 2, PATIENCE_S, "both instances")
        p = _remote(hub, timeout_s=HANG_S)
        assert p.plan(_scene(0)).seq == 0
        first = p.stats()["instances_used"][0]
        {"a": a, "b": b}[first].kill()
        {"a": a, "b": b}[first].wait(5)
        for seq in range(1, 5):
            assert p.plan(_scene(seq)).x_m == pytest.approx(1 + seq / 100)  # same answers from the other
        s = p.stats()
        assert s["failovers"] == 1 and s["instances_used"] == [first, ({"a", "b"} - {first}).pop()]
        {"a": b, "b": a}[first].kill()
        err = raised_within(lambda: p.plan(_scene(5)), PATIENCE_S, "the last instance's death to be noticed")
        assert isinstance(err, PlannerUnavailable) and "no alive planner 'echo'" in str(err), err
        p.close()


def test_realtime_reuses_the_last_target_and_counts_misses(hub):
    with serve(hub[1], hub[2], env={"ECHO_DELAY_S": "0.12"}):
        p = _remote(hub, realtime=True, deadline_s=0.03, timeout_s=2.0)
        first = p.plan(_scene(0))  # the first target is always waited for
        assert first.seq == 0
        targets = [p.plan(_scene(seq)) for seq in range(1, 11)]
        assert [t.seq for t in targets] == list(range(1, 11))  # re-labelled for the current tick
        s = p.stats()
        assert s["mode"] == "realtime" and s["deadline_misses"] >= 5
        # never waited for the slow planner: a missed tick got an older tick's target (echo: x = 1 + seq/100)
        stale = [t for t in targets if t.x_m != pytest.approx(1 + t.seq / 100)]
        assert len(stale) >= 5
        p.close()


def test_no_spawn_refuses_and_spawn_starts_a_real_service(hub):
    session, port, ns, discovery = hub
    with pytest.raises(PlannerUnavailable, match="no planner 'autopilot' alive"):
        find_or_spawn(session, discovery, "autopilot", ns, f"tcp/127.0.0.1:{port}", spawn=False, discover_s=0.2)
    child = find_or_spawn(session, discovery, "autopilot", ns, f"tcp/127.0.0.1:{port}", spawn=True, discover_s=0.2)
    try:
        assert child is not None and discovery.instances("autopilot")
        p = RemotePlanner(session, discovery, "autopilot", ns, timeout_s=5.0, spawned=child)
        p.reset("run-1", 0)
        assert p.plan(synthetic_scene("run-1")).seq == 0
        assert p.info()["planner"] == "autopilot"
        p.close()  # stops the child
        assert child.proc.returncode == 0
    finally:
        child.stop()


def test_planners_command_lists_a_served_planner_with_its_info(hub):
    session, port, ns, discovery = hub
    with serve(port, ns, name="ap1", extra=("--instance", "x1")):
        assert discovery.wait_for("ap1", 15.0)
        out = subprocess.run([sys.executable, "-m", "p2dbm_cli", "planners", "--connect", f"tcp/127.0.0.1:{port}",
                              "--namespace", ns, "--wait-s", "0.3"], capture_output=True, text=True, timeout=30,
                             cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        assert out.returncode == 0, out.stderr
        line = [ln for ln in out.stdout.splitlines() if ln.startswith("ap1")]
        assert line and "x1" in line[0] and "echo" in line[0], out.stdout
