"""Networks of the kind users bring (not the suite): built from plain XML with netconvert, as
the suite's are, into any folder. The tests of the bring-your-own path run on them.

    signal_crossing   four-arm crossing with a fixed-time traffic light (C); arms 200 m, one
                      lane each way, 50 km/h; west-east gets 10 s green, 3 s yellow, 40 s red
    curved_exit       a 150 m approach, then a last edge that runs 120 m straight and turns
                      90 degrees left on a 40 m radius: its shape's chord is far from its lane
    motorway_onramp   2-lane motorway at 120 km/h, an 80 km/h on-ramp opening a 250 m
                      acceleration lane, 2 lanes on (zipper-free: the added lane just ends)

`build(name, folder)` writes folder/plain/*.xml and folder/<name>.net.xml and returns the net.
"""
from __future__ import annotations

from pathlib import Path

from sumo_scenarios.generate import URBAN_MPS, Plain, _arc, netconvert, write_plain

MOTORWAY_MPS = 33.33  # 120 km/h
RAMP_MPS = 22.22  # 80 km/h

SIGNAL_PHASES = (("10", "G"), ("3", "y"), ("40", "r"))
"""(duration s, state) of the west-east through movement; the cross street gets the opposite."""


def signal_crossing() -> tuple[Plain, str]:
    p = Plain()
    p.node("C", 0, 0, "traffic_light")
    for k, (x, y) in {"W": (-200, 0), "E": (200, 0), "N": (0, 200), "S": (0, -200)}.items():
        p.node(k, x, y)
        p.edge(f"{k.lower()}_in", k, "C", 1, URBAN_MPS, 2)
        p.edge(f"{k.lower()}_out", "C", k, 1, URBAN_MPS, 2)
    # straight through only: the light's links are w_in, e_in (west-east) and n_in, s_in (north-south)
    for a, b in (("w_in", "e_out"), ("e_in", "w_out"), ("n_in", "s_out"), ("s_in", "n_out")):
        p.conn(a, b, 0, 0)
    return p, _tll("C", ["e_in", "n_in", "s_in", "w_in"])


def _tll(tls: str, incoming_sorted: list[str]) -> str:
    """A fixed-time program; netconvert numbers the links by incoming edge (sorted clockwise
    from north: n, e, s, w), one straight link each."""
    order = {"n_in": 0, "e_in": 1, "s_in": 2, "w_in": 3}
    phases = []
    for dur, we in SIGNAL_PHASES:
        ns = {"G": "r", "y": "r", "r": "G"}[we]
        state = ["?"] * 4
        for e in incoming_sorted:
            state[order[e]] = we if e in ("w_in", "e_in") else ns
        phases.append(f'        <phase duration="{dur}" state="{"".join(state)}"/>\n')
    return (f'<tlLogics>\n    <tlLogic id="{tls}" type="static" programID="byo" offset="0">\n'
            + "".join(phases) + "    </tlLogic>\n"
            + "".join(f'    <connection from="{a}" to="{b}" fromLane="0" toLane="0" tl="{tls}" linkIndex="{order[a]}"/>\n'
                      for a, b in (("n_in", "s_out"), ("e_in", "w_out"), ("s_in", "n_out"), ("w_in", "e_out")))
            + "</tlLogics>\n")


def curved_exit() -> tuple[Plain, str]:
    p = Plain()
    r = 40.0
    p.node("A", -150, 0); p.node("B", 0, 0); p.node("C", 120 + r, r)
    p.edge("approach", "A", "B", 2, URBAN_MPS, 2)
    p.edge("bend", "B", "C", 2, URBAN_MPS, 2, shape=[(0, 0), *_arc(120, r, r, -90, 0)])
    return p, ""


def motorway_onramp() -> tuple[Plain, str]:
    p = Plain()
    p.node("U", -800, 0); p.node("B", 0, 0); p.node("C", 250, 0); p.node("D", 900, 0)
    p.node("R", -300, -90)
    p.edge("up", "U", "B", 2, MOTORWAY_MPS, 3)
    p.edge("ramp", "R", "B", 1, RAMP_MPS, 1, shape=[(-300, -90), (-150, -30), (-50, -9.5), (0, -8.75)])
    p.edge("accel", "B", "C", 3, MOTORWAY_MPS, 3)
    p.edge("out", "C", "D", 2, MOTORWAY_MPS, 3)
    p.conn("ramp", "accel", 0, 0); p.conn("up", "accel", 0, 1); p.conn("up", "accel", 1, 2)
    p.conn("accel", "out", 1, 0); p.conn("accel", "out", 2, 1)
    return p, ""


NETWORKS = {f.__name__: f for f in (signal_crossing, curved_exit, motorway_onramp)}


def build(name: str, folder: Path) -> Path:
    """Write the plain XML and the network `name` into folder; return the .net.xml path."""
    if name not in NETWORKS:
        raise ValueError(f"unknown network {name!r}; valid: {', '.join(NETWORKS)}")
    plain, tll = NETWORKS[name]()
    folder = Path(folder)
    files = write_plain(plain, folder / "plain", name)
    if tll:
        files.append(folder / "plain" / f"{name}.tll.xml")
        files[-1].write_text(tll)
    return netconvert(files, folder / f"{name}.net.xml", name)

