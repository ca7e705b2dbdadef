"""Top-down animated GIF of an episode: lanes, vehicles, the ego, its target and plan.

An episode hook: it keeps a frame every `every` ticks (world frame) and draws them at the end.
Pillow only; nothing is imported until a GIF is drawn.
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

    def on_start(self, run_id: str, scenario: str, seed: int, config: dict) -> None:
        self.title = f"{scenario}  seed {seed}  {config.get('planner', {}).get('planner', '')}"

    def on_scene(self, scene: Scene) -> None:
        if scene.seq % self.every:
            self._pending = None
            return
        ex, ey, eyaw, ev = (float(v) for v in scene.ego_world)
        m = scene.vehicles_mask
        xy, yaw = from_frame(scene.vehicles[m, :2].astype(float), scene.vehicles[m, 2].astype(float), np.array([ex, ey]), eyaw)
        veh = np.concatenate([xy, yaw[:, None], scene.vehicles[m, 4:6]], 1)
        self._pending = {"t": scene.t_s, "ego": (ex, ey, eyaw, ev), "veh": veh, "target": None, "plan": None}
        self.frames.append(self._pending)

    def on_target(self, scene: Scene, target: Target) -> None:
        if self._pending is None:
            return
        ex, ey, eyaw, _ = self._pending["ego"]
        o = np.array([ex, ey])
        txy, _ = from_frame(np.array([[target.x_m, target.y_m]]), np.zeros(1), o, eyaw)
        self._pending["target"] = (float(txy[0, 0]), float(txy[0, 1]), target.speed_mps)
        if len(target.plan):
            pxy, _ = from_frame(target.plan[:, :2].astype(float), np.zeros(len(target.plan)), o, eyaw)
            self._pending["plan"] = pxy

    def on_end(self, result: dict) -> None:
        if self.frames:
            self.draw(result)

    def draw(self, result: dict) -> Path:
        from PIL import Image, ImageDraw  # noqa: PLC0415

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
            for row in fr["veh"][1:]:
                d.polygon(px(_corners(*row)), fill=(200, 200, 210), outline=(90, 90, 100))
            ego = fr["veh"][0]
            d.polygon(px(_corners(ex, ey, eyaw, ego[3], ego[4])), fill=(230, 70, 60), outline=(255, 255, 255))
            if fr["plan"] is not None:
                d.line(px(fr["plan"]), fill=(90, 200, 255), width=2)
            if fr["target"] is not None:
                tx, ty, _ = fr["target"]
                (qx, qy), = px(np.array([[tx, ty]]))
                d.ellipse([qx - 4, qy - 4, qx + 4, qy + 4], outline=(90, 220, 120), width=2)
            tgt = f"  target {fr['target'][2] * 3.6:4.0f} km/h" if fr["target"] else ""
            d.text((8, 8), f"{self.title}   t={fr['t']:5.1f} s  v={ev * 3.6:4.0f} km/h{tgt}", fill=(255, 255, 255))
            if k == len(self.frames) - 1:
                d.text((8, 24), f"outcome: {result.get('outcome')}  {result.get('detail', '')}", fill=(255, 220, 120))
            images.append(img)
        images += [images[-1]] * 10  # hold the last frame
        self.path.parent.mkdir(parents=True, exist_ok=True)
        images[0].save(self.path, save_all=True, append_images=images[1:], duration=int(100 * self.every), loop=0, optimize=True)
        return self.path
