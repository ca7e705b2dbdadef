"""Driving score of a long route, as the CARLA Leaderboard scores one (the paper's Table II).

    route completion  RC = the share of the route driven, in %, along the route (the farthest
                           point of the route the ego reached, over the route's length from its
                           start to the goal); 100 when the episode ends in success
    infraction penalty IP = the product of one coefficient per infraction (COEFFICIENTS)
    driving score     DS = RC x IP

Infractions, checked every tick (world frame):
    collision_pedestrian, collision_vehicle  the ego touches a road user (SUMO's report or the
        box test of bridge/rules.py); one contact counts once, the same road user again only
        after REPEAT_S apart. The episode goes on (as the Leaderboard's): a collision is no outcome.
    collision_static  the ego leaves the road (outcome offroad, which still ends the episode):
        SUMO's town has no walls or poles, and leaving the road is where a CARLA car meets them
    red_light  the ego's front crosses the stop line of a lane whose light is red for the
        ego's next edge (for every link, off the route)
    stop_sign  the ego's front crosses the stop line of a stop-controlled lane (priority_stop or
        allway_stop) without having stood (<= 1 km/h) within STOP_ZONE_M before it

An episode still ends where the ego is blocked (the outcome rules, bridge/rules.py: static),
when it leaves the road, at the goal or at the time limit; RC is then what it drove.
Pure numpy apart from `stop_lines` (sumolib, static geometry).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

COEFFICIENTS = {  # CARLA Leaderboard 1.0 penalties (the paper's Table II is scored with them)
    "collision_pedestrian": 0.50,
    "collision_vehicle": 0.60,
    "collision_static": 0.65,
    "red_light": 0.70,
    "stop_sign": 0.80,
}
INFRACTIONS = tuple(COEFFICIENTS)
REPEAT_S = 2.0  # a contact with the same road user counts again only after this long apart
STOP_SPEED_MPS = 1.0 / 3.6  # a stop at a stop sign: 1 km/h or slower (bridge/rules.py's standing speed)
STOP_ZONE_M = 5.0  # ... with the ego's front at most this far before the stop line
LATERAL_SLACK_M = 0.5  # the ego's front may be this far beyond the lane's half width and still be on it
ON_ROUTE_M = 5.0  # progress counts only while the ego is this close to the route's centreline
MAX_ADVANCE_M = 30.0  # ... and never jumps farther ahead than this in one tick


def infraction_penalty(counts: dict[str, int]) -> float:
    """IP: the product of every infraction's coefficient, once per occurrence (1.0: none)."""
    bad = sorted(set(counts) - set(COEFFICIENTS))
    if bad:
        raise ValueError(f"unknown infraction(s) {', '.join(bad)}; known: {', '.join(INFRACTIONS)}")
    return float(math.prod(COEFFICIENTS[k] ** int(n) for k, n in counts.items()))


@dataclass(frozen=True)
class StopLines:
    """The controlled lane ends of a network: rows [L] of the stop line's centre x_m, y_m, the
    lane's heading there yaw_rad and its width_m (world frame); kind "light" or "stop"; edge:
    the lane's edge; links: per lane, (next edge, traffic light id, link index) of a light."""

    xy: np.ndarray  # [L, 2]
    yaw: np.ndarray  # [L]
    width: np.ndarray  # [L]
    kind: tuple[str, ...]
    edge: tuple[str, ...]
    links: tuple[tuple[tuple[str, str, int], ...], ...]


def stop_lines(net_file: Path) -> StopLines:
    """Every car lane that ends at a traffic light or a stop sign (SUMO link state 's', or 'w' at an all-way stop)."""
    from bridge.roadmap import read_net  # lazy: sumolib through the roadmap's cache

    net = read_net(str(Path(net_file).resolve()))
    rows, kinds, edges, links = [], [], [], []
    for edge in net.getEdges(withInternal=False):
        for lane in edge.getLanes():
            if not lane.allows("passenger"):
                continue
            out = lane.getOutgoing()
            tls = tuple((c.getTo().getID(), c.getTLSID(), int(c.getTLLinkIndex())) for c in out if c.getTLSID())
            stop = any(not c.getTLSID() and c.getState() in "sw" for c in out)  # stop sign, all-way stop
            if not tls and not stop:
                continue
            shape = np.asarray(lane.getShape(), float)
            d = shape[-1] - shape[-2]
            rows.append((shape[-1, 0], shape[-1, 1], math.atan2(d[1], d[0]), lane.getWidth()))
            kinds.append("light" if tls else "stop")
            edges.append(edge.getID())
            links.append(tls)
    a = np.asarray(rows, float).reshape(-1, 4)
    return StopLines(xy=a[:, :2], yaw=a[:, 2], width=a[:, 3], kind=tuple(kinds), edge=tuple(edges), links=tuple(links))


@dataclass
class RouteScore:
    """RC, IP and the infractions of one episode; feed `update` every judged tick.

    route_s [N] and route_xy [N, 2]: the route's centreline from the ego's start (arc length,
    world frame; bridge/roadmap.RoutePath); goal_index: the route point nearest the goal;
    route_edges: the ego's edges in order (which link of a light is the ego's)."""

    route_xy: np.ndarray
    route_s: np.ndarray
    goal_index: int
    route_edges: tuple[str, ...]
    lines: StopLines
    best_s: float = 0.0
    progress: int = 0
    events: list[dict] = field(default_factory=list)
    _front: np.ndarray | None = None
    _stopped: np.ndarray | None = None
    _contact: dict[str, float] = field(default_factory=dict)

    def update(self, t_s: float, ego_xy: tuple[float, float], front_xy: tuple[float, float], speed_mps: float,
               hits: list[tuple[str, str]], light_state: Callable[[str, int], str]) -> None:
        """One tick: ego_xy its box centre, front_xy the middle of its front bumper (world
        frame); hits (road user id, "pedestrian" or "vehicle") in contact now; light_state(tls,
        link index) the SUMO state character of a light's link now."""
        self._progress(ego_xy)
        for who, kind in sorted(set(hits)):
            last = self._contact.get(who)
            if last is None or t_s - last > REPEAT_S + 1e-9:
                self.events.append({"kind": f"collision_{kind}", "t_s": round(t_s, 3), "with": who})
            self._contact[who] = t_s
        self._stop_lines(t_s, np.asarray(front_xy, float), speed_mps, light_state)

    def _progress(self, xy: tuple[float, float]) -> None:
        lo, hi = max(0, self.progress - 10), min(len(self.route_xy), self.progress + 60)
        d2 = ((self.route_xy[lo:hi] - xy) ** 2).sum(1)
        i = lo + int(np.argmin(d2))
        if d2[i - lo] <= ON_ROUTE_M**2 and self.route_s[i] - self.best_s <= MAX_ADVANCE_M:
            self.progress = max(self.progress, i)
            self.best_s = max(self.best_s, float(self.route_s[min(i, self.goal_index)]))

    def _stop_lines(self, t_s: float, front: np.ndarray, speed_mps: float, light_state) -> None:
        L = self.lines
        if len(L.kind) == 0:
            return
        c, s = np.cos(L.yaw), np.sin(L.yaw)
        rel = front - L.xy  # [L, 2]
        along, lateral = rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c
        on_lane = np.abs(lateral) <= L.width / 2 + LATERAL_SLACK_M
        if self._stopped is None:
            self._stopped = np.zeros(len(L.kind), bool)
        if speed_mps <= STOP_SPEED_MPS:
            self._stopped |= on_lane & (along >= -STOP_ZONE_M) & (along <= LATERAL_SLACK_M)
        if self._front is not None:
            prev = self._front - L.xy
            along0 = prev[:, 0] * c + prev[:, 1] * s
            for i in np.flatnonzero(on_lane & (along0 < 0.0) & (along >= 0.0) & (along0 > -MAX_ADVANCE_M)):
                self._crossed(int(i), t_s, light_state)
        self._front = front

    def _crossed(self, i: int, t_s: float, light_state) -> None:
        L = self.lines
        if L.kind[i] == "stop":
            if not self._stopped[i]:
                self.events.append({"kind": "stop_sign", "t_s": round(t_s, 3), "at": L.edge[i]})
            self._stopped[i] = False
            return
        nxt = dict(zip(self.route_edges, self.route_edges[1:])).get(L.edge[i])
        mine = [ln for ln in L.links[i] if ln[0] == nxt] or list(L.links[i])
        states = [light_state(tls, idx) for _, tls, idx in mine]
        if states and all(st in "r" for st in states):
            self.events.append({"kind": "red_light", "t_s": round(t_s, 3), "at": mine[0][1]})

    def summary(self, outcome: str) -> dict:
        """The `score` section of episode.json: RC and DS in %, IP in [0, 1], counts and events."""
        events = list(self.events)
        if outcome == "offroad":
            events.append({"kind": "collision_static", "t_s": None, "with": "the road's edge"})
        counts = {k: sum(1 for e in events if e["kind"] == k) for k in INFRACTIONS}
        total = float(self.route_s[self.goal_index])
        rc = 100.0 if outcome == "success" else 100.0 * min(self.best_s / total, 1.0) if total > 0 else 0.0
        ip = infraction_penalty(counts)
        return {"route_completion": round(rc, 3), "infraction_penalty": round(ip, 6),
                "driving_score": round(rc * ip, 3), "route_length_m": round(total, 1),
                "infractions": counts, "events": events}
