"""The planner registry: one name -> one factory. Heuristic planners register on import of
their module; learned ones import torch only when built."""
from __future__ import annotations

import importlib
from typing import Any, Callable

from planner_service.planners.base import Planner

_FACTORIES: dict[str, Callable[..., Planner]] = {}
# Modules that register planners, imported on first lookup (nothing happens at import time).
_PROVIDERS = ("planner_service.planners.heuristic", "planner_service.planners.learned",
              "planner_service.planners.p2dbm")
BRIDGE_SIDE = {"sumo": "SUMO's own driver model drives the ego (bridge-side; needs SUMO itself)"}


def register(name: str) -> Callable[[Callable[..., Planner]], Callable[..., Planner]]:
    def deco(factory: Callable[..., Planner]) -> Callable[..., Planner]:
        if name in _FACTORIES:
            raise ValueError(f"planner {name!r} registered twice")
        _FACTORIES[name] = factory
        return factory

    return deco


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


def make(name: str, **kwargs: Any) -> Planner:
    """Build planner `name`; ValueError with the valid names if unknown."""
    _load_providers()
    if name not in _FACTORIES:
        raise ValueError(f"unknown planner {name!r}; valid: {', '.join(sorted(_FACTORIES) + sorted(BRIDGE_SIDE))}")
    return _FACTORIES[name](**kwargs)
