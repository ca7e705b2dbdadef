"""The planner registry: one name -> one factory. Heuristic planners register on import of
their module; learned ones import torch only when built."""
from __future__ import annotations

import importlib
import os
from typing import Any, Callable

from planner_service.planners.base import Planner

_FACTORIES: dict[str, Callable[..., Planner]] = {}
_OPTIONS: dict[str, Callable[[], Any]] = {}  # name -> a function giving its options.OptionSet
# Modules that register planners, imported on first lookup (nothing happens at import time).
_PROVIDERS = ("planner_service.planners.heuristic", "planner_service.planners.options", "planner_service.planners.learned",
              "planner_service.planners.p2dbm", "planner_service.planners.pdm", "planner_service.planners.cvae")
BRIDGE_SIDE = {"sumo": "SUMO's own driver model drives the ego (bridge-side; needs SUMO itself)"}


def register(name: str, options: Callable[[], Any] | None = None) -> Callable[[Callable[..., Planner]], Callable[..., Planner]]:
    """Register a planner factory; options: a function giving its `options.OptionSet` (what
    --planner-kw may set, typed; see parse_options)."""
    def deco(factory: Callable[..., Planner]) -> Callable[..., Planner]:
        if name in _FACTORIES:
            raise ValueError(f"planner {name!r} registered twice")
        _FACTORIES[name] = factory
        if options is not None:
            declare_options(name, options)
        return factory

    return deco


def declare_options(name: str, options: Callable[[], Any]) -> None:
    """The options of planner `name` (for a planner whose module registers none itself)."""
    _OPTIONS[name] = options


def _load_providers() -> None:
    for mod in _PROVIDERS:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:  # the module exists but one of its imports is missing
                raise


def names() -> list[str]:
    """Every planner a planner service can host (sorted)."""
    _load_providers()
    return sorted(_FACTORIES)


def split_pairs(pairs: list[str] | None) -> dict[str, str]:
    """['samples=4', 'others=open_loop'] -> {'samples': '4', ...}; ValueError for a pair that is not KEY=VALUE."""
    out: dict[str, str] = {}
    for pair in pairs or []:
        key, sep, raw = pair.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"planner option {pair!r}: expected KEY=VALUE")
        out[key] = raw
    return out


def parse_options(name: str, pairs: list[str] | None) -> dict[str, Any]:
    """`--planner-kw` pairs for planner `name`, each converted to its type and checked against
    its range and the planner's configuration (options.OptionSet.check): ValueError with one
    line naming the option, its expected type and range. A name that is no planner of this
    installation (a served instance's own name) gets parse_kwargs's reading; its service checks."""
    _load_providers()
    declared = _OPTIONS.get(name)
    if declared is None:
        return parse_kwargs(pairs)
    return declared().check(name, split_pairs(pairs))


def parse_kwargs(pairs: list[str] | None) -> dict[str, Any]:
    """['replan_every=5', 'samples=4', 'closed_loop=false'] -> {...}: ints, floats and
    true/false become numbers and bools, anything else stays a string."""
    out: dict[str, Any] = {}
    for key, raw in split_pairs(pairs).items():
        low = raw.lower()
        if low in ("true", "false"):
            out[key] = low == "true"
            continue
        for cast in (int, float):
            try:
                out[key] = cast(raw)
                break
            except ValueError:
                continue
        else:
            out[key] = raw
    return out


def set_torch_threads(threads: int) -> None:
    """torch's CPU threads for this whole process (a `serve` process, an `eval` worker, an
    in-process run); 0 leaves torch's default. torch is imported only when threads > 0."""
    if threads < 0:
        raise ValueError(f"threads must be >= 0, got {threads}")
    if threads != 1:  # more than one torch thread (0: torch's default, one per core): idle OpenMP
        # threads sleep instead of spinning; read when torch loads. On a busy machine x6 (README, Benchmarks)
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    if threads:
        import torch  # torch loads only where a process asks for its threads (start-up time)

        if torch.get_num_threads() != threads:
            torch.set_num_threads(threads)


def make(name: str, **kwargs: Any) -> Planner:
    """Build planner `name`; ValueError with the valid names if unknown.

    `threads=N` is a setting of the process, not of a planner: it goes to set_torch_threads
    and not to the planner (the service builds one planner per run; they share one model)."""
    set_torch_threads(int(kwargs.pop("threads", 0)))
    _load_providers()
    if name not in _FACTORIES:
        raise ValueError(f"unknown planner {name!r}; valid: {', '.join(sorted(_FACTORIES) + sorted(BRIDGE_SIDE))}")
    try:
        return _FACTORIES[name](**kwargs)
    except TypeError as e:  # an option the planner does not take
        raise ValueError(f"planner {name!r}: {e}") from None
