"""Argument types of the `p2dbm` commands (both sides): checked by argparse, before anything starts."""
from __future__ import annotations

import argparse
import math
from typing import Callable


def int_at_least(lo: int) -> Callable[[str], int]:
    def parse(raw: str) -> int:
        try:
            v = int(raw)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{raw!r} is not an integer") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{v} must be >= {lo}")
        return v

    parse.__name__ = "integer"
    return parse


def float_in(lo: float, hi: float = math.inf, lo_open: bool = True) -> Callable[[str], float]:
    """A finite float in (lo, hi] (lo_open) or [lo, hi]."""

    def parse(raw: str) -> float:
        try:
            v = float(raw)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{raw!r} is not a number") from None
        if not math.isfinite(v) or (v <= lo if lo_open else v < lo) or v > hi:
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(f"{raw} must be in {left}{lo:g}, {hi:g}]")
        return v

    parse.__name__ = "number"
    return parse
