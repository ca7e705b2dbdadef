"""A live one-line progress display for `p2dbm run` on a terminal (`--quiet` turns it off).

An episode hook: sim time / limit, ticks, the planner's wall time per tick (p50 so far) and,
for a remote planner, the deadline misses; redrawn in place at most every `every_s` seconds
on stderr, so stdout keeps only the result line."""
from __future__ import annotations

import sys
import time
from typing import Any, Callable, TextIO

import numpy as np


class ProgressLine:
    def __init__(self, stream: TextIO | None = None, stats: Callable[[], dict] | None = None, every_s: float = 0.25):
        self.stream = stream if stream is not None else sys.stderr
        self.stats, self.every_s = stats, every_s
        self._limit_s = 0.0
        self._t0 = 0.0
        self._last_draw = -1e9
        self._ms: list[float] = []
        self._width = 0
        self._label = ""

    def on_start(self, run_id: str, scenario: str, seed: int, config: dict) -> None:
        self._limit_s = float(config.get("rules", {}).get("time_limit_s", 0.0))
        self._label = f"{scenario} seed {seed}"

    def on_scene(self, scene: Any) -> None:
        self._t0 = time.perf_counter()
        self._draw(scene.t_s, scene.seq)

    def on_target(self, scene: Any, target: Any) -> None:
        self._ms.append((time.perf_counter() - self._t0) * 1e3)

    def line(self, t_s: float, ticks: int) -> str:
        p50 = f"{float(np.median(self._ms)):.1f}" if self._ms else "-"
        misses = ""
        if self.stats is not None:
            s = self.stats() or {}
            if s.get("mode") == "realtime":
                misses = f", misses {s.get('deadline_misses', 0)}"
            if s.get("failovers"):
                misses += f", failovers {s['failovers']}"
        return f"{self._label}: t {t_s:5.1f} / {self._limit_s:.0f} s, tick {ticks}, planner p50 {p50} ms{misses}"

    def _draw(self, t_s: float, ticks: int, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_draw < self.every_s:
            return
        self._last_draw = now
        text = self.line(t_s, ticks)
        self.stream.write("\r" + text.ljust(self._width))
        self.stream.flush()
        self._width = len(text)

    def on_end(self, result: dict) -> None:
        if self._width:  # leave the terminal line clean for the result line
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
