"""Typed planner options: what `--planner-kw KEY=VALUE` may set on a registered planner, with
its type (a field's annotation in the planner's config dataclasses), its range and its
default, checked before anything starts (`planners.parse_options`): a wrong key, type or
range is one ValueError line naming the option, what it expects and the planner.

A planner declares them when it registers (`register(name, options=...)`, a function, so
nothing is read before a planner is asked about). The heuristic planners register none of
their own: theirs are declared at the end of this module, from AutopilotConfig.
"""
from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields
from typing import Any, Callable, Mapping

from planner_service.planners import declare_options
from planner_service.planners.heuristic import AutopilotConfig

_KINDS = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a string",
          "floats": "numbers separated by '{sep}'"}


@dataclass(frozen=True)
class Option:
    """One option. kind: int, float, bool, str or floats (a list of numbers, written with
    `sep` between them, as the planner reads it). lo/hi: inclusive bounds (lo_open: lo excluded)."""

    name: str
    kind: str
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] = ()
    sep: str = ","

    def expected(self) -> str:
        what = _KINDS[self.kind].format(sep=self.sep)
        if self.choices:
            what = "one of " + ", ".join(self.choices)
        elif self.lo is not None and self.hi is not None:
            what += f" in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]"
        elif self.lo is not None:
            what += f" {'>' if self.lo_open else '>='} {self.lo:g}"
        elif self.hi is not None:
            what += f" <= {self.hi:g}"
        default = self.default
        if self.kind == "floats" and self.default is not None:
            default = self.sep.join(f"{v:g}" for v in self.default) or "empty"
        return what if self.default is None else f"{what} (default {str(default).lower() if isinstance(default, bool) else default})"

    def _in_range(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        low = self.lo is None or (v > self.lo if self.lo_open else v >= self.lo)
        return low and (self.hi is None or v <= self.hi)

    def convert(self, raw: Any) -> Any:
        """The typed value (floats: the planner's own text for the list); ValueError if it is not one."""
        text = str(raw).strip()
        try:
            if self.kind == "bool":
                if isinstance(raw, bool) or text.lower() in ("true", "false"):
                    return raw if isinstance(raw, bool) else text.lower() == "true"
                raise ValueError
            if self.kind == "str":
                if self.choices and text not in self.choices:
                    raise ValueError
                return text
            if self.kind == "floats":
                values = [float(x) for x in text.replace(";", ",").replace("/", ",").split(",") if x.strip()]
                if not all(self._in_range(v) for v in values):  # none: the list is empty (a switch off)
                    raise ValueError
                return self.sep.join(repr(v) for v in values)
            if isinstance(raw, bool):
                raise ValueError
            v = int(text) if self.kind == "int" else float(text)
            if not self._in_range(float(v)):
                raise ValueError
            return v
        except ValueError:
            raise ValueError(f"--planner-kw {self.name}={raw}: expected {self.expected()}") from None


THREADS = Option("threads", "int", 0, lo=0)
"""Every planner's: torch threads of the process (planners.set_torch_threads; 0 = torch's default)."""
CHECKPOINT = Option("checkpoint", "str")
"""A learned planner's (OptionSet.checkpoint): its model file, as --checkpoint."""


@dataclass(frozen=True)
class OptionSet:
    """A planner's options; validate: the whole configuration's own checks on the typed values
    (torch-free; ValueError), for what one option alone does not show."""

    options: Mapping[str, Option]
    validate: Callable[[dict[str, Any]], Any] | None = None
    checkpoint: bool = False  # a learned planner: `checkpoint` is an option too

    def check(self, planner: str, values: Mapping[str, Any]) -> dict[str, Any]:
        known = {THREADS.name: THREADS, **({CHECKPOINT.name: CHECKPOINT} if self.checkpoint else {}), **self.options}
        out: dict[str, Any] = {}
        for key, raw in values.items():
            if key not in known:
                raise ValueError(f"--planner-kw {key}={raw}: planner {planner!r} has no option {key!r}; "
                                 f"valid: {', '.join(sorted(known))}")
            try:
                out[key] = known[key].convert(raw)
            except ValueError as e:
                raise ValueError(f"{e} for planner {planner!r}") from None
        if self.validate is not None:
            try:
                self.validate({k: v for k, v in out.items() if k not in (THREADS.name, CHECKPOINT.name)})
            except (TypeError, ValueError) as e:
                raise ValueError(f"--planner-kw for planner {planner!r}: {e}") from None
        return out


def _kind(annotation: Any) -> str | None:
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    if text in ("int", "float", "bool", "str"):
        return text
    return "floats" if text.replace(" ", "").startswith("tuple[float") else None


def from_dataclasses(*classes: type, ranges: Mapping[str, tuple] | None = None,
                     choices: Mapping[str, tuple[str, ...]] | None = None, skip: tuple[str, ...] = (),
                     sep: str = ",", defaults: Mapping[str, Any] | None = None) -> dict[str, Option]:
    """An Option per field of `classes` whose annotation is int, float, bool, str or
    tuple[float, ...]; ranges: name -> (lo, hi) or (lo, hi, lo_open), None for no bound;
    defaults: values that replace the fields' defaults (a preset's)."""
    out: dict[str, Option] = {}
    for cls in classes:
        for f in fields(cls):
            kind = _kind(f.type)
            if kind is None or f.name in skip:
                continue
            default = f.default if f.default is not MISSING else None
            default = (defaults or {}).get(f.name, default)
            lo, hi, lo_open = (tuple((ranges or {}).get(f.name, ())) + (None, None, False))[:3]
            out[f.name] = Option(f.name, kind, default, lo, hi, bool(lo_open), tuple((choices or {}).get(f.name, ())), sep)
    return out


def _floats_as_tuples(values: Mapping[str, Any], options: Mapping[str, Option]) -> dict[str, Any]:
    """Typed values with each floats option as the tuple its config holds."""
    return {k: tuple(float(x) for x in v.split(options[k].sep)) if options[k].kind == "floats" else v
            for k, v in values.items()}


# ---- the heuristic planners (their module declares no options) ---------------------------------
AUTOPILOT_RANGES = {"junction_lookahead_s": (0, None), "lookahead_s": (0, None), "bbox_factor": (0, None, True),
                    "target_speed_factor": (0, None, True), "aim_time_s": (0, None, True), "step_s": (0, None, True),
                    "junction_near_m": (0, None), "action_noise": (0, None)}


def _autopilot(skip: tuple[str, ...] = (), fixed: Mapping[str, Any] | None = None) -> OptionSet:
    opts = from_dataclasses(AutopilotConfig, ranges=AUTOPILOT_RANGES, skip=skip)
    return OptionSet(opts, lambda kw: AutopilotConfig(**{**(fixed or {}), **kw}))


declare_options("autopilot", _autopilot)
declare_options("data_policy", lambda: _autopilot(skip=("action_noise",), fixed={"action_noise": 0.01}))
