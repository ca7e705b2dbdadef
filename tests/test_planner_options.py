"""Typed planner options (planners.parse_options): every registered planner declares its
`--planner-kw` keys with a type and range that its own defaults pass; a wrong key, type or
range is one line naming the option, what it expects and the planner; no torch is loaded."""
from __future__ import annotations

import subprocess
import sys

import pytest

from fixtures import ROOT
from planner_service import planners


@pytest.mark.parametrize("name", planners.names())
def test_every_planner_declares_options_its_defaults_pass(name):
    spec = planners._OPTIONS[name]()
    defaults = {k: o.default for k, o in spec.options.items() if o.default is not None}
    pairs = [f"{k}={'/'.join(map(str, v)) if isinstance(v, tuple) else str(v).lower() if isinstance(v, bool) else v}"
             for k, v in defaults.items()]
    typed = planners.parse_options(name, pairs)
    for k, v in defaults.items():
        if spec.options[k].kind != "floats":
            assert typed[k] == v and type(typed[k]) is type(v), (k, typed[k], v)


@pytest.mark.parametrize("name, pair, says", [
    ("p2dbm_route", "samples=abc", "--planner-kw samples=abc: expected an integer >= 1 (default 4) for planner 'p2dbm_route'"),
    ("p2dbm", "samples=2.5", "expected an integer >= 1"),
    ("p2dbm", "worst_weight=2", "worst_weight=2: expected a number in [0, 1]"),
    ("p2dbm", "lane_gap=maybe", "lane_gap=maybe: expected true or false"),
    ("p2dbm", "discount=0", "discount=0: expected a number in (0, 1]"),
    ("p2dbm_route", "follow_accels_mps2=1.5,x", "follow_accels_mps2=1.5,x: expected numbers separated by ','"),
    ("autopilot", "lookahead_s=-1", "lookahead_s=-1: expected a number >= 0"),
    ("il", "speed_step=8", "speed_step=8: expected an integer in [0, 7]"),
    ("cvae", "ego_latents=0", "ego_latents=0: expected an integer >= 1"),
    ("pdm", "step_s=0", "step_s=0: expected a number > 0"),
    ("autopilot", "samples=4", "planner 'autopilot' has no option 'samples'; valid: action_noise, aim_time_s"),
    ("autopilot", "threads=-1", "threads=-1: expected an integer >= 0"),
])
def test_a_wrong_option_is_one_line_naming_it(name, pair, says):
    with pytest.raises(ValueError) as e:
        planners.parse_options(name, [pair])
    assert says in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_options_are_typed_without_torch_and_unknown_names_are_guessed():
    code = ("import sys; from planner_service import planners; "
            "print(planners.parse_options('p2dbm_route', ['samples=8', 'lane_gap=false', 'collision=5', "
            "'keep_lane_accels_mps2=-3;0'])); print(planners.parse_options('my_served_name', ['x=1'])); "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [
        "{'samples': 8, 'lane_gap': False, 'collision': 5.0, 'keep_lane_accels_mps2': '-3.0,0.0'}", "{'x': 1}", "False"]
