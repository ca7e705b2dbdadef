"""Checkpoints: a weights-only `torch.save` of {"state_dict", "meta_json"} and, for a run that
can be resumed, "train_state" (optimiser and scheduler state dicts, the torch RNG state: only
tensors, numbers, strings and containers); `meta_json` is a JSON string (model/feature/train
configs, data provenance, git commit, metrics, training progress), so loading with
`torch.load(weights_only=True)` unpickles no arbitrary objects."""
from __future__ import annotations

import dataclasses
import io
import json
import os
import subprocess
from pathlib import Path
from typing import Any

import torch

from planner_service.model.config import FeatureConfig, ModelConfig, from_dict
from planner_service.model.network import P2DBM
from planner_service.planners.base import file_sha256  # noqa: F401  (the one definition; importable from here)


class CheckpointError(ValueError):
    """A checkpoint that is missing or unreadable: one line saying what and what to do."""


def git_commit(repo: Path | None = None) -> str:
    """HEAD of the repository holding this file, with '+dirty' if it has local changes."""
    cwd = repo or Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return head + ("+dirty" if dirty else "") if head else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def save(path: Path, model: P2DBM, meta: dict[str, Any], train_state: dict[str, Any] | None = None) -> None:
    """Atomic write (tmp file + rename): an interrupted save never leaves a broken checkpoint."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {**meta, "model": _asdict(model.cfg), "features": _asdict(model.fc)}
    tmp = path.with_suffix(path.suffix + ".tmp")
    blob = {"state_dict": model.state_dict(), "meta_json": json.dumps(meta)}
    if train_state is not None:
        blob["train_state"] = train_state
    torch.save(blob, tmp)
    os.replace(tmp, path)


def _asdict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


def _blob(path: Path, map_location: str = "cpu", data: bytes | None = None) -> dict:
    """The safe-loaded checkpoint dict; `data`: the file's bytes, already read."""
    path = Path(path)
    if data is None and not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found: train one with `p2dbm train --out {path}` "
                              "or pass checkpoint=PATH")
    try:
        blob = torch.load(path if data is None else io.BytesIO(data), map_location=map_location, weights_only=True)
        blob["meta"] = json.loads(blob["meta_json"])
        return blob
    except Exception as e:  # torch/pickle/json/key errors all mean the same to a user
        raise CheckpointError(f"checkpoint {path} is corrupt or not a p2dbm checkpoint "
                              f"({type(e).__name__}: {str(e)[:120]}); retrain it with `p2dbm train`") from None


def read_meta(path: Path) -> dict[str, Any]:
    """The meta of a checkpoint (CheckpointError if missing or corrupt)."""
    return _blob(path)["meta"]


def load_train_state(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """-> ({"state_dict", "meta"}, train_state) of a resumable checkpoint (safe-loaded)."""
    blob = _blob(path)
    if "train_state" not in blob or "progress" not in blob["meta"]:
        raise CheckpointError(f"checkpoint {path} holds no training state: it cannot be resumed")
    return {"state_dict": blob["state_dict"], "meta": blob["meta"]}, blob["train_state"]


def load(path: Path, map_location: str = "cpu", data: bytes | None = None) -> tuple[P2DBM, dict[str, Any]]:
    """-> (model in eval mode, meta). CheckpointError if missing or corrupt. `data`: the
    file's bytes when the caller has read them already (to hash them: one read)."""
    blob = _blob(path, map_location, data)
    meta = blob["meta"]
    try:
        model = P2DBM(from_dict(ModelConfig, meta["model"]), from_dict(FeatureConfig, meta["features"]))
        model.load_state_dict(blob["state_dict"])
    except Exception as e:  # config/key/shape errors all mean the same to a user
        raise CheckpointError(f"checkpoint {path} is corrupt or not a p2dbm checkpoint "
                              f"({type(e).__name__}: {str(e)[:120]}); retrain it with `p2dbm train`") from None
    model.eval()
    return model, meta
