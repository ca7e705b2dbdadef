"""Every command with bad arguments: exit code 2, one line on stderr, no traceback, and the
process ends by itself (a hang is the subprocess timeout, generous for a loaded CI machine:
a case that spawns `p2dbm serve` starts two interpreters). Real processes; nothing starts
SUMO before the mistake is found, and a planner only where the planner itself rejects an option."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from fixtures import ROOT
from planner_service import transport

pytestmark = pytest.mark.integration

NET = "sumo_scenarios/onramp_short/net.net.xml"
CKPT = "planner_service/checkpoints/cpu_multimodal.pt"

CASES = [
    # (argv, a piece of the one stderr line)
    (["nope"], "unknown command 'nope'"),
    (["scenarios", "--bogus"], "unrecognized arguments"),
    (["run", "--seed", "-1"], "--seed: -1 must be >= 0"),
    (["run", "--seed", "abc"], "is not an integer"),
    (["run", "--seed", "-1", "--inproc"], "--seed: -1 must be >= 0"),
    (["run", "--time-limit", "-5"], "--time-limit"),
    (["run", "--time-limit", "nan", "--inproc"], "--time-limit"),
    (["run", "--out", "/proc/nope"], "--out /proc/nope: cannot write there"),
    (["run", "--render", "/proc/x.gif", "--inproc"], "--render /proc/x.gif: cannot write there"),
    (["run", "--record", "/proc/x.mcap"], "--record /proc/x.mcap: cannot write there"),
    (["run", "--from", "E1", "--to", "E9"], "--from/--to/--routes need --net"),
    (["run", "--scenario", "nope"], "unknown scenario 'nope'"),
    (["run", "--planner", "nope", "--inproc"], "unknown planner 'nope'"),
    (["run", "--planner", "nope"], "not a planner this installation can start"),
    (["run", "--planner", "a/b"], "planner name 'a/b'"),
    (["run", "--planner-kw", "bogus"], "expected KEY=VALUE"),
    (["run", "--planner-kw", "bogus=1", "--inproc"], "bogus"),
    (["run", "--planner-kw", "bogus=1"], "bogus"),  # refused by the spawned planner, in one line
    (["run", "--planner", "sumo", "--planner-kw", "a=1"], "takes no --planner-kw"),
    (["run", "--checkpoint", "/nope.pt"], "checkpoint /nope.pt not found"),
    (["run", "--net", "/nope.net.xml", "--from", "a", "--to", "b"], "does not exist"),
    (["run", "--net", NET], "--net needs --from EDGE and --to EDGE"),
    (["run", "--net", NET, "--from", "a", "--to", "out"], "edge 'a' is not in"),
    (["run", "--flow-rate", "0"], "--flow-rate"),
    (["run", "--deadline-ms", "0"], "--deadline-ms"),
    (["run", "--timeout-s", "-1"], "--timeout-s"),
    (["run", "--first-timeout-s", "0"], "--first-timeout-s"),
    (["run", "--discover-s", "-1"], "--discover-s"),
    (["run", "--connect", "nope"], "endpoint 'nope'"),
    (["run", "--namespace", "a//b"], "namespace 'a//b'"),
    (["serve"], "required: --planner"),
    (["serve", "--planner", "nope"], "unknown planner 'nope'"),
    (["serve", "--planner", "autopilot", "--workers", "0"], "--workers: 0 must be >= 1"),
    (["serve", "--planner", "autopilot", "--name", "a/b"], "planner name 'a/b'"),
    (["serve", "--planner", "autopilot", "--instance", "a b"], "instance 'a b'"),
    (["serve", "--planner", "autopilot", "--checkpoint", "/nope"], "checkpoint '/nope' not found"),
    (["serve", "--planner", "autopilot", "--planner-kw", "x"], "expected KEY=VALUE"),
    (["serve", "--planner", "autopilot", "--planner-kw", "bogus=1"], "bogus"),
    (["serve", "--planner", "autopilot", "--listen", "nope"], "endpoint 'nope'"),
    (["planners", "--wait-s", "-1"], "--wait-s"),
    (["planners", "--namespace", ""], "namespace"),
    (["watch", "--every", "0"], "--every"),
    (["watch", "--duration", "-1"], "--duration"),
    (["replay", "/nope.mcap", "--planner", "autopilot"], "not found"),
    (["replay", "README.md", "--planner", "autopilot"], "is not an MCAP recording"),
    (["replay"], "required"),
    (["bench", "nope"], "invalid choice"),
    (["bench", "transport", "--n", "0"], "--n: 0 must be >= 1"),
    (["eval", "--planners", "nope", "--inproc"], "unknown planner"),
    (["collect", "--workers", "0"], "--workers: 0 must be >= 1"),
    (["eval", "--inproc", "--scenarios", "nope"], "unknown scenario"),
    (["eval", "--inproc", "--seeds", "5-2"], "bad seed range"),
    (["eval", "--inproc", "--time-limit", "-1"], "--time-limit"),
    (["collect", "--seeds", "5-"], "--seeds must start at an integer >= 1000"),
    (["collect", "--samples", "0"], "--samples must be >= 1"),
    (["collect", "--planner", "nope"], "unknown planner 'nope'"),
    (["collect", "--planner", "autopilot", "--planner-kw", "nope=1"], "planner 'autopilot' has no option 'nope'"),
    (["run", "--planner", "p2dbm_route", "--planner-kw", "samples=abc"], "samples=abc: expected an integer >= 1"),
    (["run", "--planner", "autopilot", "--inproc", "--planner-kw", "bbox_factor=-1"],
     "bbox_factor=-1: expected a number > 0"),
    (["run", "--planner", "p2dbm", "--planner-kw", "lane_modes=true", "--planner-kw", "learned_modes=false",
      "--planner-kw", "proposals=true"], "lane_modes decodes the learned ego modes a second time"),
    (["serve", "--planner", "pdm", "--planner-kw", "speed_fractions=fast"], "speed_fractions=fast: expected numbers"),
    (["eval", "--inproc", "--planners", "p2dbm", "--planner-kw", "others=nope"], "expected one of reactive"),
    (["collect", "--planner", "autopilot", "--planner-kw", "nope"], "--planner-kw"),
    (["dataset"], "required: --data"),
    (["dataset", "--data", "/nope"], "/nope/train does not exist"),
    (["train", "--data", "/nope", "--out", "/tmp/p2dbm-cli-test.pt"], "/nope/train does not exist"),
    (["forecast-eval", "--checkpoint", "/nope.pt", "--data", "/nope"], "/nope.pt not found"),
    (["forecast-eval", "--checkpoint", CKPT, "--data", "/nope"], "does not exist"),
    (["train-plant", "--data", "/nope", "--out", "/tmp/p2dbm-cli-test.pt"], "/nope is not a directory"),
    (["train-plant", "--data", "/nope", "--out", "/tmp/p2dbm-cli-test.pt", "--epochs", "0"], "--epochs"),
    (["train", "--data", "/nope", "--out", "/tmp/p2dbm-cli-test.pt", "--ego-target", "oracle"], "--ego-target"),
]

def _run(argv: list[str], tmp_path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), **{transport.LOCAL_PORT_ENV: str(40000 + os.getpid() % 20000)})
    return subprocess.run([sys.executable, "-m", "p2dbm_cli", *argv], capture_output=True, text=True,
                          timeout=180, cwd=tmp_path if argv[0] in ("collect", "eval") else ROOT, env=env)


def _check(out: subprocess.CompletedProcess, needle: str) -> None:
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    assert "Traceback" not in out.stderr
    assert len(lines) == 1, lines
    assert needle in lines[0], lines[0]


@pytest.mark.parametrize("argv,needle", CASES, ids=[" ".join(a) or "-" for a, _ in CASES])
def test_a_user_mistake_is_one_line_and_exit_2(argv, needle, tmp_path):
    if argv[0] in ("train", "train-plant", "forecast-eval"):
        pytest.importorskip("torch")
    if argv[0] in ("replay",) and len(argv) > 1 and argv[1] == "README.md":
        argv = ["replay", str(ROOT / "README.md"), *argv[2:]]
    if "--out" not in argv and argv[0] == "run":
        argv = [*argv, "--out", str(tmp_path / "out")]
    _check(_run(argv, tmp_path), needle)
    assert not (tmp_path / "out" / "episode.json").exists()
