"""`p2dbm run` shows a live progress line on a terminal (stderr), none with --quiet or when
stderr is not a terminal; the result line stays alone on stdout."""
from __future__ import annotations

import io
import os
import pty
import subprocess
import sys

import pytest

from bridge.progress import ProgressLine
from fixtures import ROOT
from fixtures.scenes import synthetic_scene


def test_the_line_shows_sim_time_ticks_planner_ms_and_misses():
    out = io.StringIO()
    line = ProgressLine(out, stats=lambda: {"mode": "realtime", "deadline_misses": 3}, every_s=0.0)
    line.on_start("r", "onramp_yield", 4, {"rules": {"time_limit_s": 30.0}})
    for seq in range(3):
        scene = synthetic_scene("r", seq=seq, vehicles=3, road=10)
        scene.t_s = seq * 0.1
        line.on_scene(scene)
        line.on_target(scene, None)
    text = out.getvalue()
    assert "onramp_yield seed 4: t   0.2 / 30 s, tick 2, planner p50" in text and "misses 3" in text
    line.on_end({})
    assert out.getvalue().endswith("\r")  # the line is wiped for the result line


def _run_on_a_tty(tmp_path, *extra: str) -> tuple[int, str, str]:
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "p2dbm_cli", "run", "--inproc", "--time-limit", "2",
                             "--out", str(tmp_path / "o"), *extra], stdout=subprocess.PIPE, stderr=slave,
                            cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    os.close(slave)
    err = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        err += chunk
    out, _ = proc.communicate(timeout=120)
    os.close(master)
    return proc.returncode, out.decode(), err.decode(errors="replace")


@pytest.mark.integration
def test_run_on_a_terminal_shows_progress_and_quiet_turns_it_off(tmp_path):
    pytest.importorskip("libsumo")
    code, out, err = _run_on_a_tty(tmp_path)
    assert code == 0 and "tick" in err and "/ 2 s" in err and "TIMEOUT" in out
    assert "tick" not in out
    code, out, err = _run_on_a_tty(tmp_path, "--quiet")
    assert code == 0 and "tick" not in err and "TIMEOUT" in out
