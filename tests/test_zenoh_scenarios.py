"""Every scenario: the autopilot over Zenoh (a `p2dbm serve` process) gives the same episode
as in-process (lockstep mode is deterministic). Short episodes (12 s simulated)."""
import pytest

import sumo_scenarios
from bridge.client import Discovery, RemotePlanner
from bridge.episode import EpisodeConfig, run_episode
from fixtures.services import open_hub, serve
from planner_service import planners, transport

pytestmark = pytest.mark.integration
KEYS = ("outcome", "detail", "ticks", "sim_time_s", "distance_m", "mean_speed_mps", "min_goal_distance_m")


@pytest.fixture(scope="module")
def remote_autopilot():
    port = transport.free_port()
    session = open_hub(port)
    ns = f"t{port}"
    discovery = Discovery(session, ns)
    with serve(port, ns, planner="autopilot", name="ap"):
        assert discovery.wait_for("ap", 20.0), "the served autopilot never came up"
        yield RemotePlanner(session, discovery, "ap", ns)
    discovery.close()
    session.close()


@pytest.mark.parametrize("name", sumo_scenarios.names())
def test_zenoh_equals_inproc(remote_autopilot, name):
    cfg = EpisodeConfig(name, 0, "autopilot", time_limit_s=12.0)
    a = run_episode(cfg, planners.make("autopilot")).to_dict()
    b = run_episode(cfg, remote_autopilot).to_dict()
    assert {k: a[k] for k in KEYS} == {k: b[k] for k in KEYS}
    assert b["wall"]["planner_stats"]["transport"] == "zenoh"
