"""Top-down animated GIF of an episode: lanes, vehicles, the ego, its route and goal, the
target waypoint and plan, and for planners that search, their decision: every candidate ego
trajectory coloured by its value (the chosen one highlighted) and the others' sampled futures.

An episode hook: it keeps a frame every `every` ticks (world frame) and draws them at the end.
The decision comes from an in-process planner's `last_search` (plans [C, L, 4], values [C],
best, rollouts_xy [N, T, A, 2], rollouts_mask [A], seq; ego frame of the planned scene), set
as `recorder.planner`; a planner over Zenoh sends only its plan and `mode_values`, which are
drawn. Pillow only; nothing is imported until a GIF is drawn.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bridge.roadmap import RoadMap
from planner_service.geometry import from_frame
from planner_service.wire import Scene, Target

PX_PER_M = 4.0
VIEW_M = 70.0  # half-width of the view around the ego
ROUTE = (230, 200, 90)
GOAL = (255, 215, 0)
PLAN = (90, 200, 255)  # the plan the Target carries
CHOSEN = (0, 255, 255)  # the chosen candidate of a search
WAYPOINT = (90, 220, 120)
OTHERS_FUTURE = (150, 120, 200)


def _world(local_xy: np.ndarray, origin: np.ndarray, yaw: float) -> np.ndarray:
    """Ego-frame points [..., 2] -> world."""
    xy, _ = from_frame(local_xy.reshape(-1, 2), np.zeros(len(local_xy.reshape(-1, 2))), origin, yaw)
    return xy.reshape(local_xy.shape)


def _value_colour(v: float, lo: float, hi: float) -> tuple[int, int, int]:
    """Low value red, high value green."""
    f = 0.5 if hi - lo < 1e-9 else (v - lo) / (hi - lo)
    return int(230 * (1 - f) + 40 * f), int(60 * (1 - f) + 200 * f), 60


def _star(x: float, y: float, r: float) -> list[tuple[float, float]]:
    pts = []
    for i in range(10):
        a = math.pi / 2 + i * math.pi / 5
        rr = r if i % 2 == 0 else r * 0.45
        pts.append((x + rr * math.cos(a), y - rr * math.sin(a)))
    return pts


def _legend(d, size: int, search: bool) -> None:
    items = [("box", (230, 70, 60), "ego"), ("box", (200, 200, 210), "other vehicles"), ("dots", ROUTE, "route"),
             ("star", GOAL, "goal"), ("circle", WAYPOINT, "target waypoint (~0.5 s)"), ("line", PLAN, "planned trajectory")]
    if search:
        items += [("line", CHOSEN, "chosen candidate (value)"), ("line", (230, 60, 60), "candidates: low value"),
                  ("line", (40, 200, 60), "candidates: high value"), ("line", OTHERS_FUTURE, "others' sampled futures")]
    x0, y0 = 8, size - 14 * len(items) - 10
    d.rectangle([x0 - 4, y0 - 4, x0 + 190, size - 6], fill=(20, 22, 26), outline=(80, 80, 90))
    for i, (kind, col, label) in enumerate(items):
        y = y0 + 14 * i + 5
        if kind == "box":
            d.rectangle([x0, y - 3, x0 + 14, y + 3], fill=col)
        elif kind == "dots":
            for j in range(3):
                d.ellipse([x0 + 5 * j, y - 1.5, x0 + 5 * j + 3, y + 1.5], fill=col)
        elif kind == "star":
            d.polygon(_star(x0 + 7, y, 6), fill=col)
        elif kind == "circle":
            d.ellipse([x0 + 3, y - 4, x0 + 11, y + 4], outline=col, width=2)
        else:
            d.line([(x0, y), (x0 + 14, y)], fill=col, width=3)
        d.text((x0 + 22, y - 6), label, fill=(220, 220, 220))


def _corners(cx: float, cy: float, yaw: float, length: float, width: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2, width / 2
    loc = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    return np.stack([cx + c * loc[:, 0] - s * loc[:, 1], cy + s * loc[:, 0] + c * loc[:, 1]], 1)


@dataclass
class GifRecorder:
    path: Path
    roadmap: RoadMap
    every: int = 2
    frames: list[dict] = field(default_factory=list)
    _pending: dict | None = None
    title: str = ""
    planner: object | None = None  # an in-process planner with `last_search`, for the decision
    _search: dict | None = None  # the last replan's decision, in the world frame

    def attach(self, planner: object) -> None:
        """The episode's planner: an in-process one with `last_search` shows its decision."""
        self.planner = planner

    def on_start(self, run_id: str, scenario: str, seed: int, config: dict) -> None:
        self.title = f"{scenario}  seed {seed}  {config.get('planner', {}).get('planner', '')}"

    def on_scene(self, scene: Scene) -> None:
        if scene.seq % self.every:
            self._pending = None
            return
        ex, ey, eyaw, ev = (float(v) for v in scene.ego_world)
        o = np.array([ex, ey])
        m = scene.vehicles_mask
        xy, yaw = from_frame(scene.vehicles[m, :2].astype(float), scene.vehicles[m, 2].astype(float), o, eyaw)
        veh = np.concatenate([xy, yaw[:, None], scene.vehicles[m, 4:6]], 1)
        route = scene.route[scene.route_mask, :2].astype(float)
        self._pending = {"t": scene.t_s, "ego": (ex, ey, eyaw, ev), "veh": veh, "target": None, "plan": None,
                         "route": _world(route, o, eyaw), "goal": _world(scene.goal[None, :2].astype(float), o, eyaw)[0],
                         "values": None, "mode": -1, "search": None}
        self.frames.append(self._pending)

    def on_target(self, scene: Scene, target: Target) -> None:
        trace = getattr(self.planner, "last_search", None)
        if trace is not None and getattr(trace, "seq", None) == scene.seq:  # a fresh replan: keep it (world frame)
            o, eyaw = np.asarray(scene.ego_world[:2], float), float(scene.ego_world[2])
            plans = np.asarray(trace.plans, float)[..., :2]
            roll = np.asarray(trace.rollouts_xy, float)  # [N, T, A, 2]
            mask = np.asarray(trace.rollouts_mask, bool)
            roll = roll[:, :, mask[: roll.shape[2]]] if roll.ndim == 4 else roll
            others = roll[:, :, 1:].transpose(0, 2, 1, 3).reshape(-1, roll.shape[1], 2) if roll.ndim == 4 else roll
            self._search = {"plans": _world(plans, o, eyaw), "values": np.asarray(trace.values, float),
                            "best": int(trace.best), "others": _world(others, o, eyaw)}
        if self._pending is None:
            return
        ex, ey, eyaw, _ = self._pending["ego"]
        o = np.array([ex, ey])
        txy, _ = from_frame(np.array([[target.x_m, target.y_m]]), np.zeros(1), o, eyaw)
        self._pending["target"] = (float(txy[0, 0]), float(txy[0, 1]), target.speed_mps)
        if len(target.plan):
            self._pending["plan"] = np.concatenate([o[None], _world(target.plan[:, :2].astype(float), o, eyaw)])
        if len(target.mode_values):
            self._pending["values"] = np.asarray(target.mode_values, float)
            self._pending["mode"] = int(target.mode)
        self._pending["search"] = self._search

    def on_end(self, result: dict) -> None:
        if self.frames:
            self.draw(result)

    def draw(self, result: dict) -> Path:
        from PIL import Image, ImageDraw  # lazy: pillow (the sim extra), only for --render

        size = int(2 * VIEW_M * PX_PER_M)
        rm = self.roadmap
        images = []
        for k, fr in enumerate(self.frames):
            ex, ey, eyaw, ev = fr["ego"]

            def px(p: np.ndarray) -> list[tuple[float, float]]:
                return [((x - ex + VIEW_M) * PX_PER_M, (VIEW_M - (y - ey)) * PX_PER_M) for x, y in p]

            img = Image.new("RGB", (size, size), (34, 36, 40))
            d = ImageDraw.Draw(img)
            idx = rm.query(ex, ey, VIEW_M * 1.5)
            for i in idx:  # lane samples as short strokes of the lane width
                c, s = math.cos(rm.yaw[i]), math.sin(rm.yaw[i])
                a = rm.xy[i]
                b = a + 4.2 * np.array([c, s])
                col = (70, 72, 80) if not rm.in_junction[i] else (82, 78, 70)
                d.line(px(np.stack([a, b])), fill=col, width=max(1, int(rm.width[i] * PX_PER_M)))
            for i in idx[::2]:
                d.point(px(rm.xy[i:i + 1]), fill=(120, 120, 128))
            for box in rm.stop_boxes:
                d.polygon(px(_corners(*box)), outline=(220, 60, 60))
            if fr.get("route") is not None and len(fr["route"]) > 1:
                for q in px(fr["route"][::2]):
                    d.ellipse([q[0] - 1.5, q[1] - 1.5, q[0] + 1.5, q[1] + 1.5], fill=ROUTE)
            if fr.get("goal") is not None:
                (gx, gy), = px(fr["goal"][None])
                d.polygon(_star(gx, gy, 9), fill=GOAL, outline=(0, 0, 0))
            search = fr.get("search")
            if search is not None:
                for line in search["others"]:  # the others' sampled futures, faint
                    d.line(px(line), fill=OTHERS_FUTURE, width=1)
            for row in fr["veh"][1:]:
                d.polygon(px(_corners(*row)), fill=(200, 200, 210), outline=(90, 90, 100))
            ego = fr["veh"][0]
            d.polygon(px(_corners(ex, ey, eyaw, ego[3], ego[4])), fill=(230, 70, 60), outline=(255, 255, 255))
            if search is not None:
                vals = search["values"]
                lo, hi = float(vals.min()), float(vals.max())
                labelled: list[tuple[float, float]] = []
                for c in np.argsort(vals):  # best drawn last
                    if c == search["best"]:
                        continue
                    line = search["plans"][c]
                    d.line(px(line), fill=_value_colour(vals[c], lo, hi), width=1)
                    (qx, qy), = px(line[-1:])
                    if all(abs(qx - a) + abs(qy - b) > 14 for a, b in labelled):  # one label per end point
                        d.text((qx + 2, qy - 5), f"{vals[c]:.2f}", fill=_value_colour(vals[c], lo, hi))
                        labelled.append((qx, qy))
                best = search["plans"][search["best"]]
                d.line(px(best), fill=CHOSEN, width=4)
                (qx, qy), = px(best[-1:])
                d.text((qx + 3, qy - 6), f"{vals[search['best']]:.2f}", fill=CHOSEN)
            if fr["plan"] is not None:
                d.line(px(fr["plan"]), fill=PLAN, width=2)
            if fr["target"] is not None:
                tx, ty, _ = fr["target"]
                (qx, qy), = px(np.array([[tx, ty]]))
                d.ellipse([qx - 4, qy - 4, qx + 4, qy + 4], outline=WAYPOINT, width=2)
            tgt = f"  target {fr['target'][2] * 3.6:4.0f} km/h" if fr["target"] else ""
            d.text((8, 8), f"{self.title}   t={fr['t']:5.1f} s  v={ev * 3.6:4.0f} km/h{tgt}", fill=(255, 255, 255))
            if fr.get("values") is not None and search is None:
                vs = " ".join(f"{'[' if i == fr['mode'] else ''}{v:.2f}{']' if i == fr['mode'] else ''}"
                              for i, v in enumerate(fr["values"][:16]))
                d.text((8, 40), f"mode values: {vs}", fill=(200, 200, 200))
            _legend(d, size, search is not None)
            if k == len(self.frames) - 1:
                d.text((8, 24), f"outcome: {result.get('outcome')}  {result.get('detail', '')}", fill=(255, 220, 120))
            images.append(img)
        images += [images[-1]] * 10  # hold the last frame
        self.path.parent.mkdir(parents=True, exist_ok=True)
        images[0].save(self.path, save_all=True, append_images=images[1:], duration=int(100 * self.every), loop=0, optimize=True)
        return self.path
