"""Static road geometry, read once per network with sumolib (no libsumo here).

`RoadMap` resamples every passenger lane (junction-internal lanes included) every
`ROAD_SPACING_M` and keeps numpy arrays in the world frame, with a grid hash for radius
queries. `route_polyline` turns an edge route into the centreline the ego should follow.
"""
from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner_service.wire import ROAD_SPACING_M, ROUTE_SPACING_M

CELL_M = 25.0


def resample(shape: np.ndarray, ds: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ds metres along a polyline [N, 2] (first point included) and their headings."""
    seg = np.diff(shape, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    keep = seg_len > 1e-6
    if not keep.any():
        return shape[:1].copy(), np.zeros(1)
    shape = np.concatenate([shape[:1], shape[1:][keep]])
    seg, seg_len = seg[keep], seg_len[keep]
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = np.arange(0.0, cum[-1] + 1e-9, ds)
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = (s - cum[idx]) / seg_len[idx]
    pts = shape[idx] + seg[idx] * frac[:, None]
    yaw = np.arctan2(seg[idx, 1], seg[idx, 0])
    return pts, yaw


def _lane_change_flags(net_file: Path) -> dict[str, tuple[bool, bool]]:
    """(can_left, can_right) restrictions per lane id from the raw XML (sumolib lacks them).
    Absent attribute = unrestricted; a list without 'passenger' (or 'all') = a solid line."""
    flags: dict[str, tuple[bool, bool]] = {}
    for _, el in ET.iterparse(str(net_file)):
        if el.tag == "lane":
            def ok(attr: str) -> bool:
                v = el.get(attr)
                return v is None or "passenger" in v.split() or "all" in v.split()
            flags[el.get("id", "")] = (ok("changeLeft"), ok("changeRight"))
    return flags


@dataclass
class RoadMap:
    """World-frame lane samples. Arrays [N]: xy [N, 2], yaw, width, speed, in_junction,
    can_left, can_right, lane (index into lane_ids)."""

    net_file: Path
    xy: np.ndarray
    yaw: np.ndarray
    width: np.ndarray
    speed: np.ndarray
    in_junction: np.ndarray
    can_left: np.ndarray
    can_right: np.ndarray
    lane: np.ndarray
    lane_ids: list[str]
    _cells: dict[tuple[int, int], np.ndarray]
    lights: list[tuple[str, int]]
    """(tls id, link index) of each row of `light_boxes`."""
    light_boxes: np.ndarray
    """[L, 5] cx, cy, yaw, length, width: the last metres of each signalised approach lane."""
    stop_boxes: np.ndarray
    """[S, 5] the same for lanes ending at a stop sign (link state 's' or all-way 'w')."""

    @classmethod
    def load(cls, net_file: Path) -> "RoadMap":
        return _load_cached(str(Path(net_file).resolve()))

    def query(self, x: float, y: float, radius_m: float) -> np.ndarray:
        """Indices of samples within radius_m of (x, y), nearest first."""
        r = int(math.ceil(radius_m / CELL_M))
        cx, cy = int(math.floor(x / CELL_M)), int(math.floor(y / CELL_M))
        parts = [self._cells[(i, j)] for i in range(cx - r, cx + r + 1) for j in range(cy - r, cy + r + 1) if (i, j) in self._cells]
        if not parts:
            return np.zeros(0, np.int64)
        idx = np.concatenate(parts)
        d2 = (self.xy[idx, 0] - x) ** 2 + (self.xy[idx, 1] - y) ** 2
        keep = d2 <= radius_m * radius_m
        idx, d2 = idx[keep], d2[keep]
        return idx[np.argsort(d2, kind="stable")]

    def lateral_offset(self, x: float, y: float, search_m: float = 8.0) -> float:
        """Distance from (x, y) to the nearest lane centreline, minus that lane's half width
        (<= 0 means on a lane). Uses the sample segments near the point; +inf if none."""
        idx = self.query(x, y, search_m)
        if len(idx) == 0:
            return math.inf
        c, s = np.cos(self.yaw[idx]), np.sin(self.yaw[idx])
        dx, dy = x - self.xy[idx, 0], y - self.xy[idx, 1]
        along = np.clip(c * dx + s * dy, 0.0, ROAD_SPACING_M)
        lat = np.hypot(dx - along * c, dy - along * s)
        return float(np.min(lat - self.width[idx] / 2))


@functools.lru_cache(maxsize=16)
def read_net(net_file: str):
    """The sumolib network (internal lanes included), read once per process and file."""
    import sumolib  # lazy: sumolib (the sim extra; 0.2 s to import); static geometry only, never libsumo

    return sumolib.net.readNet(net_file, withInternal=True)


@functools.lru_cache(maxsize=16)
def _load_cached(net_file: str) -> RoadMap:
    net = read_net(net_file)
    flags = _lane_change_flags(Path(net_file))
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("xy", "yaw", "width", "speed", "junction", "left", "right", "lane")}
    lane_ids: list[str] = []
    for edge in net.getEdges(withInternal=True):
        internal = edge.getFunction() == "internal"
        if edge.getFunction() not in ("", "normal", "internal"):
            continue
        lanes = edge.getLanes()
        for lane in lanes:
            if not lane.allows("passenger"):
                continue
            pts, yaw = resample(np.asarray(lane.getShape(), float), ROAD_SPACING_M)
            n = len(pts)
            li = len(lane_ids)
            lane_ids.append(lane.getID())
            fl, fr = flags.get(lane.getID(), (True, True))
            idx = lane.getIndex()
            has_left = idx + 1 < len(lanes) and lanes[idx + 1].allows("passenger")
            has_right = idx > 0 and lanes[idx - 1].allows("passenger")
            cols["xy"].append(pts)
            cols["yaw"].append(yaw)
            cols["width"].append(np.full(n, lane.getWidth()))
            cols["speed"].append(np.full(n, lane.getSpeed()))
            cols["junction"].append(np.full(n, internal))
            cols["left"].append(np.full(n, fl and has_left and not internal))
            cols["right"].append(np.full(n, fr and has_right and not internal))
            cols["lane"].append(np.full(n, li))
    lights, light_boxes, stop_boxes = _control_boxes(net)
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    keys = np.floor(cat["xy"] / CELL_M).astype(np.int64)
    cells: dict[tuple[int, int], list[int]] = {}
    for i, (kx, ky) in enumerate(keys):
        cells.setdefault((int(kx), int(ky)), []).append(i)
    return RoadMap(
        net_file=Path(net_file), xy=cat["xy"], yaw=cat["yaw"], width=cat["width"], speed=cat["speed"],
        in_junction=cat["junction"].astype(bool), can_left=cat["left"].astype(bool),
        can_right=cat["right"].astype(bool), lane=cat["lane"].astype(np.int64), lane_ids=lane_ids,
        _cells={k: np.asarray(v, np.int64) for k, v in cells.items()},
        lights=lights, light_boxes=light_boxes, stop_boxes=stop_boxes,
    )


def _end_box(lane, box_len_m: float = 4.0) -> tuple[float, float, float, float, float]:
    shape = np.asarray(lane.getShape(), float)
    d = shape[-1] - shape[-2]
    yaw = math.atan2(d[1], d[0])
    cx, cy = shape[-1] - box_len_m / 2 * np.array([math.cos(yaw), math.sin(yaw)])
    return float(cx), float(cy), yaw, box_len_m, float(lane.getWidth())


def _control_boxes(net) -> tuple[list[tuple[str, int]], np.ndarray, np.ndarray]:
    lights: list[tuple[str, int]] = []
    lboxes, sboxes, seen_stop = [], [], set()
    for edge in net.getEdges(withInternal=False):
        for lane in edge.getLanes():
            if not lane.allows("passenger"):
                continue
            for c in lane.getOutgoing():
                if c.getTLSID():
                    key = (c.getTLSID(), int(c.getTLLinkIndex()))
                    if key not in lights:
                        lights.append(key)
                        lboxes.append(_end_box(lane))
                elif c.getState() in ("s", "w") and lane.getID() not in seen_stop:
                    seen_stop.add(lane.getID())
                    sboxes.append(_end_box(lane))
    return lights, np.asarray(lboxes, float).reshape(-1, 5), np.asarray(sboxes, float).reshape(-1, 5)


@dataclass(frozen=True)
class RoutePath:
    """The ego's route as a centreline in the world frame, every ROUTE_SPACING_M.
    xy [N, 2], yaw [N], width [N], s [N] (arc length from the start)."""

    xy: np.ndarray
    yaw: np.ndarray
    width: np.ndarray
    s: np.ndarray

    def project(self, x: float, y: float, hint: int = 0, window: int = 60) -> int:
        """Index of the route point nearest (x, y), searched near `hint` (progress is monotone)."""
        lo, hi = max(0, hint - 10), min(len(self.xy), hint + window)
        d2 = ((self.xy[lo:hi] - (x, y)) ** 2).sum(1)
        i = lo + int(np.argmin(d2))
        if d2[i - lo] > 100.0:  # lost (e.g. at the start): global search
            i = int(np.argmin(((self.xy - (x, y)) ** 2).sum(1)))
        return i


def route_polyline(net_file: Path, edges: tuple[str, ...], depart_lane: int, depart_pos_m: float,
                   goal_xy: tuple[float, float] | None = None, extend_m: float = 60.0) -> RoutePath:
    """Lane-level centreline along `edges`: lanes are chosen backwards from the last edge so
    that every step follows a real connection; the first edge starts on `depart_lane` and
    blends over to the chosen lane. Ends `extend_m` past the point nearest `goal_xy`."""
    net = read_net(str(Path(net_file).resolve()))
    E = [net.getEdge(e) for e in edges]
    # choose lanes backwards
    lanes = [None] * len(E)
    vias: list[str | None] = [None] * len(E)
    last_lanes = [ln for ln in E[-1].getLanes() if ln.allows("passenger")]
    lanes[-1] = last_lanes[0]
    for i in range(len(E) - 2, -1, -1):
        conns = [c for c in E[i].getConnections(E[i + 1]) if c.getFromLane().allows("passenger")]
        if not conns:
            raise ValueError(f"route {edges}: no connection from edge {edges[i]} to {edges[i + 1]}")
        to_idx = lanes[i + 1].getIndex()
        pref = depart_lane if i == 0 else to_idx
        conns.sort(key=lambda c: (c.getToLane().getIndex() != to_idx, abs(c.getFromLane().getIndex() - pref)))
        c = conns[0]
        lanes[i] = c.getFromLane()
        vias[i] = c.getViaLaneID() or None
    pts: list[np.ndarray] = []
    widths: list[np.ndarray] = []
    first = E[0].getLane(min(depart_lane, E[0].getLaneNumber() - 1))
    for i, lane in enumerate(lanes):
        shape = np.asarray(lane.getShape(), float)
        if i == 0:
            a = np.asarray(first.getShape(), float)
            pa, _ = resample(a, 1.0)
            pb, _ = resample(shape, 1.0)
            n = min(len(pa), len(pb))
            start = int(min(max(depart_pos_m, 0.0), n - 1))
            blend = np.clip((np.arange(n) - start) / max(min(40.0, n - start), 1.0), 0, 1)
            w = 0.5 - 0.5 * np.cos(np.pi * blend)
            shape = (1 - w[:, None]) * pa[:n] + w[:, None] * pb[:n]
            shape = shape[start:]
        pts.append(shape)
        widths.append(np.full(len(shape), lane.getWidth()))
        via = vias[i]
        while via:
            vl = net.getLane(via)
            vs = np.asarray(vl.getShape(), float)
            pts.append(vs)
            widths.append(np.full(len(vs), vl.getWidth()))
            outs = vl.getOutgoing()
            via = outs[0].getViaLaneID() if outs and outs[0].getViaLaneID() else None
    poly = np.concatenate(pts)
    wpoly = np.concatenate(widths)
    xy, yaw = resample(poly, ROUTE_SPACING_M)
    # width per sample: nearest polyline vertex
    d2 = ((xy[:, None, :] - poly[None, ::4, :]) ** 2).sum(-1)
    width = wpoly[::4][np.argmin(d2, 1)]
    if goal_xy is not None:
        g = int(np.argmin(((xy - np.asarray(goal_xy)) ** 2).sum(1)))
        end = min(len(xy), g + int(extend_m / ROUTE_SPACING_M) + 1)
        xy, yaw, width = xy[:end], yaw[:end], width[:end]
    s = np.arange(len(xy)) * ROUTE_SPACING_M
    return RoutePath(xy=xy, yaw=yaw, width=width, s=s)
