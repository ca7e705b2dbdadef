"""The ten merge scenarios as data: one folder each with `net.net.xml` and `scenario.toml`.

`names()` lists them, `load(name)` reads one into a frozen, validated `Scenario`. stdlib only
(tomllib); importing this package does nothing. The networks are built by `generate.py`.

scenario.toml schema (world frame of the net, metres, seconds):

    description = "one line"
    time_limit_s = 60.0
    static_limit_s = 6.0            # optional
    wait_limit_s = 60.0             # optional: standing this long in all is static (bridge/rules.py)
    [ego]
    route = ["ramp", "accel", "out"]   # start edge .. goal edge (a connected path)
    depart_lane = 0
    depart_pos_m = 5.0
    goal_xy_m = [150.0, -5.25]         # success = ego within 10 m
    merge_xy_m = [50.0, -8.75]         # where the ego meets the stream (density checks, analysis)
    [traffic]
    warmup_s = 40.0                    # optional; traffic runs this long before the ego appears
    speed_factor_range = [0.7, 1.3]    # optional
    min_gap_range_m = [2.0, 6.0]       # optional
    [[traffic.flow]]                   # one per lane of one route; rate_vps is the density knob
    route = ["up", "main", "accel", "out"]
    depart_lane = 1
    rate_vps = 0.6
    depart_speed = "max"               # optional, default "desired"
    [[pedestrians]]                    # optional
    edges = ["eb_in", "eb_out"]
    rate_pps = 0.05
    [scoring]                          # optional
    mode = "outcome"                   # "outcome" (Table I: the first collision ends the episode) or
                                       # "route" (Table II: driving score, collisions are infractions;
                                       # bridge/route_score.py)

A scenario folder of one's own (`p2dbm scenario new`) has the same schema, plus optionally
`net_file = "net.net.xml"` (top level) and `traffic.route_files = ["demand.rou.xml"]` (the
network's own demand, relative to the folder; then flows may be empty).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent
DEPART_SPEEDS = ("desired", "max", "speedLimit", "random", "avg", "last")
SCORING_MODES = ("outcome", "route")


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def _check_range(r: tuple[float, float], lo: float, hi: float, what: str) -> None:
    _check(len(r) == 2 and lo <= r[0] <= r[1] <= hi, f"{what} must be [a, b] with {lo} <= a <= b <= {hi}, got {r}")


def _check_route(route: tuple[str, ...], what: str) -> None:
    _check(len(route) > 0 and all(isinstance(e, str) and e for e in route), f"{what} must be a non-empty list of edge ids")


@dataclass(frozen=True)
class Flow:
    """Poisson traffic on one lane of one route."""
    route: tuple[str, ...]          # edge ids, first..last
    depart_lane: int                # lane index on route[0] (0 = rightmost; 0 is a sidewalk where there is one)
    rate_vps: float                 # arrival rate, vehicles per second on that lane
    depart_speed: str = "desired"   # SUMO departSpeed: a keyword or a number in m/s

    def __post_init__(self) -> None:
        _check_route(self.route, "flow route")
        _check(self.depart_lane >= 0, f"flow depart_lane must be >= 0, got {self.depart_lane}")
        _check(math.isfinite(self.rate_vps) and 0 < self.rate_vps <= 3.0,
               f"flow rate_vps must be in (0, 3] vehicles/s, got {self.rate_vps}")
        ok = self.depart_speed in DEPART_SPEEDS or self.depart_speed.replace(".", "", 1).isdigit()
        _check(ok, f"flow depart_speed must be a number or one of {', '.join(DEPART_SPEEDS)}, got {self.depart_speed!r}")


@dataclass(frozen=True)
class PedestrianFlow:
    """Poisson pedestrians walking along `edges` (sidewalks)."""
    edges: tuple[str, ...]
    rate_pps: float                 # persons per second

    def __post_init__(self) -> None:
        _check_route(self.edges, "pedestrian edges")
        _check(math.isfinite(self.rate_pps) and 0 < self.rate_pps <= 2.0,
               f"pedestrian rate_pps must be in (0, 2], got {self.rate_pps}")


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str                          # one line
    folder: Path
    net_file: Path
    ego_route: tuple[str, ...]                # the ego's full route, start edge .. goal edge
    ego_depart_lane: int
    ego_depart_pos_m: float
    goal_xy_m: tuple[float, float]            # world frame; success = ego within 10 m
    merge_xy_m: tuple[float, float]           # world frame; where the ego meets the dense stream
    time_limit_s: float
    static_limit_s: float = 6.0               # paper: <= 1 km/h for more than 6 s
    wait_limit_s: float = 60.0                # standing this long in all, a reason ahead or not (bridge/rules.py)
    warmup_s: float = 40.0                    # traffic runs this long before the ego appears
    speed_factor_range: tuple[float, float] = (0.7, 1.3)   # paper: target speed 0.7-1.3 x limit
    min_gap_range_m: tuple[float, float] = (2.0, 6.0)      # paper: distance to leader U[2, 6] m
    flows: tuple[Flow, ...] = ()
    pedestrians: tuple[PedestrianFlow, ...] = ()
    route_files: tuple[Path, ...] = ()         # a network's own demand (SUMO route files), loaded beside the flows
    scoring: str = "outcome"                   # SCORING_MODES: Table I's outcome, or Table II's driving score

    def __post_init__(self) -> None:
        _check(bool(self.name), "name must not be empty")
        _check(bool(self.description) and "\n" not in self.description, "description must be one non-empty line")
        _check_route(self.ego_route, "ego route")
        _check(self.ego_depart_lane >= 0, f"ego depart_lane must be >= 0, got {self.ego_depart_lane}")
        _check(math.isfinite(self.ego_depart_pos_m) and self.ego_depart_pos_m >= 0,
               f"ego depart_pos_m must be >= 0, got {self.ego_depart_pos_m}")
        for what, xy in (("goal_xy_m", self.goal_xy_m), ("merge_xy_m", self.merge_xy_m)):
            _check(len(xy) == 2 and all(math.isfinite(v) for v in xy), f"{what} must be two finite numbers, got {xy}")
        _check(0 < self.time_limit_s <= 600, f"time_limit_s must be in (0, 600], got {self.time_limit_s}")
        _check(0 < self.static_limit_s <= self.time_limit_s, f"static_limit_s must be in (0, time_limit_s], got {self.static_limit_s}")
        _check(math.isfinite(self.wait_limit_s) and self.wait_limit_s > 0,
               f"wait_limit_s must be positive, got {self.wait_limit_s}")
        _check(0 <= self.warmup_s <= 600, f"warmup_s must be in [0, 600], got {self.warmup_s}")
        _check_range(self.speed_factor_range, 0.1, 3.0, "speed_factor_range")
        _check_range(self.min_gap_range_m, 0.0, 20.0, "min_gap_range_m")
        _check(len(self.flows) > 0 or len(self.route_files) > 0,
               "a merge scenario needs at least one traffic flow (or route_files)")
        _check(self.scoring in SCORING_MODES, f"scoring mode must be one of {', '.join(SCORING_MODES)}, got {self.scoring!r}")
        for f in self.route_files:
            _check(Path(f).is_file(), f"route file {f} does not exist")
        _check(self.net_file.is_file(), f"network file {self.net_file} is missing (run python -m sumo_scenarios.generate)")


def names() -> list[str]:
    """Sorted names of the scenario folders (those with a scenario.toml)."""
    return sorted(p.parent.name for p in ROOT.glob("*/scenario.toml"))


def select(spec: str) -> list[str]:
    """'all' or 'a,b' -> scenario names, where an entry may also be a scenario folder (a path
    to a folder with a scenario.toml, e.g. from `p2dbm scenario new`: returned as its resolved
    path) or a folder of scenario folders (every one of them, sorted; e.g. the held-out
    family's, sumo_scenarios/heldout.py); ValueError naming the unknown ones and the valid ones."""
    valid = names()
    chosen = valid if spec == "all" else [s.strip() for s in spec.split(",") if s.strip()]
    chosen = [c for s in chosen for c in (_folders_in(s) or [s])]
    out = [s if s in valid else str(Path(s).resolve()) if is_folder(s) else None for s in chosen]
    bad = [s for s, o in zip(chosen, out) if o is None]
    if bad or not chosen:
        raise ValueError(f"unknown scenario(s) {', '.join(bad) or '(none)'}; valid: {', '.join(valid)}, "
                         "a folder with a scenario.toml (p2dbm scenario new), or a folder of such folders")
    return out  # type: ignore[return-value]


def _folders_in(spec: str) -> list[str]:
    """The scenario folders directly under `spec` when it is a folder of them (not itself one)."""
    if spec in names() or is_folder(spec) or not Path(spec).is_dir():
        return []
    return [str(p.parent) for p in sorted(Path(spec).glob("*/scenario.toml"))]


def is_folder(spec: str | Path) -> bool:
    """Does `spec` name a scenario folder (not a suite name): a folder with a scenario.toml?"""
    return str(spec) not in names() and (Path(spec) / "scenario.toml").is_file()


def label(spec: str) -> str:
    """The name a scenario spec (a suite name or a folder path) goes by in results: the name itself or the folder's."""
    return Path(spec).name if is_folder(spec) else spec


def _pair(v) -> tuple[float, float]:
    return tuple(float(x) for x in v)  # type: ignore[return-value]


def _from_dict(name: str, folder: Path, d: dict) -> Scenario:
    ego, traffic = d["ego"], d.get("traffic", {})
    optional = {}
    for key in ("static_limit_s", "wait_limit_s"):
        if key in d:
            optional[key] = float(d[key])
    for key in ("warmup_s",):
        if key in traffic:
            optional[key] = float(traffic[key])
    for key in ("speed_factor_range", "min_gap_range_m"):
        if key in traffic:
            optional[key] = _pair(traffic[key])
    flows = tuple(Flow(route=tuple(f["route"]), depart_lane=int(f["depart_lane"]), rate_vps=float(f["rate_vps"]),
                       depart_speed=str(f.get("depart_speed", "desired"))) for f in traffic.get("flow", []))
    peds = tuple(PedestrianFlow(edges=tuple(p["edges"]), rate_pps=float(p["rate_pps"])) for p in d.get("pedestrians", []))
    if "route_files" in traffic:
        optional["route_files"] = tuple(folder / str(f) for f in traffic["route_files"])
    if "scoring" in d:
        optional["scoring"] = str(d["scoring"].get("mode", "outcome"))
    return Scenario(
        name=name, description=str(d["description"]), folder=folder, net_file=folder / str(d.get("net_file", "net.net.xml")),
        ego_route=tuple(ego["route"]), ego_depart_lane=int(ego["depart_lane"]),
        ego_depart_pos_m=float(ego["depart_pos_m"]), goal_xy_m=_pair(ego["goal_xy_m"]),
        merge_xy_m=_pair(ego["merge_xy_m"]), time_limit_s=float(d["time_limit_s"]),
        flows=flows, pedestrians=peds, **optional)


def load(name: str) -> Scenario:
    """Read sumo_scenarios/<name>/scenario.toml, or <name>/scenario.toml when `name` is a
    scenario folder (`is_folder`; its name is the folder's). Raises ValueError naming what is wrong."""
    valid = names()
    if name in valid:
        folder = ROOT / name
    elif is_folder(name):
        folder = Path(name).resolve()
        name = folder.name
    else:
        raise ValueError(f"unknown scenario {name!r}; valid: {', '.join(valid)}, or a folder with a scenario.toml")
    path = folder / "scenario.toml"
    try:
        with path.open("rb") as f:
            d = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from None
    try:
        return _from_dict(name, folder, d)
    except KeyError as e:
        raise ValueError(f"{path}: missing field {e.args[0]!r}") from None
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: {e}") from None
