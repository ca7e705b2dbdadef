"""`p2dbm eval` over Zenoh and on Ray give the same episodes as in-process planners in a
process pool (lockstep). Real SUMO, real Zenoh on loopback (own port range and namespace),
a real local Ray."""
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

SAME = ("outcome", "detail", "ticks", "sim_time_s", "distance_m", "mean_speed_mps", "min_goal_distance_m", "stats")


def _env(port: int) -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), P2DBM_LOCAL_PORT=str(port))


def _p2dbm(*args: str, env: dict, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "p2dbm_cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=env)


def _episodes(out, planner: str) -> dict:
    return {p.parent.name: json.loads(p.read_text()) for p in (out / "episodes" / planner).glob("*/s*/episode.json")}


def test_eval_over_zenoh_equals_inproc_and_uses_a_served_instance(tmp_path):
    port = 20000 + transport.free_port() % 30000  # a local slot range of our own
    env = _env(port)
    ns = f"ev{port}"
    grid = ["--scenarios", "onramp_yield", "--seeds", "100,101", "--time-limit", "6", "--workers", "2", "--no-progress"]
    inproc = _p2dbm("eval", "--planners", "autopilot,pdm", *grid, "--inproc", "--out", str(tmp_path / "inproc"), env=env)
    assert inproc.returncode == 0, inproc.stderr
    # an instance served under its own name (a "remote" planner joining the sweep), pdm spawned by eval
    served = subprocess.Popen([sys.executable, "-m", "p2dbm_cli", "serve", "--planner", "autopilot", "--name", "ap_x",
                               "--namespace", ns], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    try:
        assert "p2dbm serve: autopilot as ap_x" in served.stdout.readline()  # up (a busy machine may take a while)
        remote = _p2dbm("eval", "--planners", "ap_x,pdm", *grid, "--namespace", ns, "--out", str(tmp_path / "zenoh"),
                        env=env)
    finally:
        served.terminate()
        served.wait(10)
    assert remote.returncode == 0, remote.stdout[-2000:] + remote.stderr[-2000:]
    assert "planner ap_x: alive, used" in remote.stdout and "planner pdm: started" in remote.stdout
    for a_name, b_name in (("autopilot", "ap_x"), ("pdm", "pdm")):
        a, b = _episodes(tmp_path / "inproc", a_name), _episodes(tmp_path / "zenoh", b_name)
        assert sorted(a) == sorted(b) == ["s100", "s101"]
        for seed in a:
            for k in SAME:
                assert a[seed][k] == b[seed][k], (a_name, seed, k)
            assert b[seed]["wall"]["planner_stats"]["transport"] == "zenoh"
            assert b[seed]["config"]["planner"]["planner"] == a_name


def test_eval_over_zenoh_unknown_name_is_one_line_exit_2(tmp_path):
    port = 20000 + transport.free_port() % 30000
    p = _p2dbm("eval", "--planners", "nobody_here", "--scenarios", "onramp_yield", "--seeds", "100", "--no-spawn",
               "--namespace", f"ev{port}", "--out", str(tmp_path), env=_env(port), timeout=120)
    assert p.returncode == 2 and "nobody_here" in p.stderr and "Traceback" not in p.stderr


def test_ray_backend_equals_process_backend(tmp_path):
    pytest.importorskip("ray")
    from bridge.evaluate import Job, run_grid

    def jobs(out):
        return [Job("autopilot", "onramp_yield", seed, out, time_limit_s=4.0) for seed in (100, 101)]

    a = run_grid(jobs(tmp_path / "process"), 2, progress=False)
    b = run_grid(jobs(tmp_path / "ray"), 2, progress=False, backend="ray")
    assert len(a) == len(b) == 2
    for ra, rb in zip(sorted(a, key=lambda r: r["seed"]), sorted(b, key=lambda r: r["seed"])):
        for k in SAME:
            assert ra[k] == rb[k], k
    # resumable: nothing left to run, the results are read back
    again = run_grid(jobs(tmp_path / "ray"), 2, progress=False, backend="ray")
    assert sorted(r["seed"] for r in again) == [100, 101]


def test_cvae_over_zenoh_equals_inproc(tmp_path):
    """The cvae planner spawned by eval (`p2dbm serve`, a torch search behind Zenoh) drives
    the same episodes as in the worker processes; a tiny random-weight checkpoint keeps it short."""
    torch = pytest.importorskip("torch")
    import dataclasses

    from planner_service.model import checkpoint as ckpt
    from planner_service.model.config import preset
    from planner_service.model.network import P2DBM

    p = preset("cpu", variant="cvae")
    torch.manual_seed(0)
    path = tmp_path / "tiny_cvae.pt"
    ckpt.save(path, P2DBM(dataclasses.replace(p.model, dim=32, heads=2, enc_layers=1, dec_layers=1, latent=8),
                          p.features), {"note": "random weights for tests"})
    port = 20000 + transport.free_port() % 30000
    env = _env(port)
    grid = ["--planners", "cvae", "--scenarios", "onramp_yield", "--seeds", "100,101", "--time-limit", "4",
            "--workers", "2", "--no-progress", "--checkpoint", str(path), "--planner-kw", "ego_latents=3",
            "--planner-kw", "samples=2", "--planner-kw", "threads=1"]
    inproc = _p2dbm("eval", *grid, "--inproc", "--out", str(tmp_path / "inproc"), env=env)
    assert inproc.returncode == 0, inproc.stderr
    remote = _p2dbm("eval", *grid, "--namespace", f"cv{port}", "--out", str(tmp_path / "zenoh"), env=env)
    assert remote.returncode == 0, remote.stdout[-2000:] + remote.stderr[-2000:]
    assert "planner cvae: started" in remote.stdout
    a, b = _episodes(tmp_path / "inproc", "cvae"), _episodes(tmp_path / "zenoh", "cvae")
    assert sorted(a) == sorted(b) == ["s100", "s101"]
    for seed in a:
        assert b[seed]["outcome"] != "error", b[seed]["detail"]
        for k in SAME:
            assert a[seed][k] == b[seed][k], (seed, k)
        assert b[seed]["wall"]["planner_stats"]["transport"] == "zenoh"
