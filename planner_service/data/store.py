"""The on-disk sample store: one .npy per field, read through memory maps.

Layout: STORE/<split>/<field>.npy, each [N, ...] (fields of `featurize_scene` plus fut
[N, A, H, 4] and fut_mask [N, A, H]), and STORE/meta.json (feature config, source manifest
hash, counts). Built once from a collection; `Store.batch` reads only the rows it needs.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Iterator

import numpy as np
from tqdm import tqdm

from planner_service.data.episodes import SPLITS, DataError, episode_files, episode_samples, manifest_hash, raw_payloads, read_episode
from planner_service.data.search_plans import has_targets, read_targets
from planner_service.model.config import FeatureConfig

FORMAT = "p2dbm-samples/2"  # 2: ego_choice beside ego_plan


def default_store_dir(data_dir: Path, fc: FeatureConfig) -> Path:
    """DIR/samples-<hash of the feature config>: a changed featurizer config gets a new store."""
    h = hashlib.sha256(json.dumps(dataclasses.asdict(fc), sort_keys=True).encode()).hexdigest()[:10]
    return Path(data_dir) / f"samples-{h}"


def build_store(data_dir: Path, out: Path, fc: FeatureConfig, max_samples: dict | None = None,
                progress: bool = True, splits: tuple[str, ...] = SPLITS) -> Path:
    """Featurize every episode of data_dir's `splits` into out/. Writes meta.json last, so an
    interrupted build is rebuilt next time rather than read half-written."""
    out = Path(out)
    meta = {"format": FORMAT, "features": dataclasses.asdict(fc), "source": str(data_dir),
            "manifest_sha256": manifest_hash(data_dir), "counts": {}}
    for split in splits:
        files = episode_files(data_dir, split)
        with_plans = has_targets(files)  # a search driver's collection: its plans become fields too
        upper = sum(1 for f in files for _ in raw_payloads(f))
        cap = (max_samples or {}).get(split) or upper
        n, arrays = 0, None
        (out / split).mkdir(parents=True, exist_ok=True)
        bar = tqdm(total=min(cap, upper), desc=f"samples {split}", disable=not progress, unit="sample")
        for path in files:
            scenes = read_episode(path)
            targets = (read_targets(path) or [None] * len(scenes)) if with_plans else None
            for s in episode_samples(scenes, fc, targets):
                if arrays is None:
                    arrays = {k: np.lib.format.open_memmap(out / split / f"{k}.npy", "w+", v.dtype, (upper,) + v.shape)
                              for k, v in s.items()}
                for k, v in s.items():
                    arrays[k][n] = v
                n += 1
                bar.update()
                if n >= cap:
                    break
            if n >= cap:
                break
        bar.close()
        if arrays is None:
            raise DataError(f"{data_dir}/{split}: no scene has any future step (episodes too short?)")
        for k, a in arrays.items():
            a.flush()
        meta["counts"][split] = n
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    return out


def ensure_store(data_dir: Path, fc: FeatureConfig, store_dir: Path | None = None, progress: bool = True,
                 splits: tuple[str, ...] = SPLITS) -> Path:
    """The store for data_dir with at least `splits` (built if missing or stale; a store of
    the val split only, as forecast-eval builds, is rebuilt with both for training)."""
    store_dir = Path(store_dir) if store_dir else default_store_dir(data_dir, fc)
    meta = store_dir / "meta.json"
    if meta.is_file():
        m = json.loads(meta.read_text())
        if (m.get("format") == FORMAT and m.get("features") == dataclasses.asdict(fc) and m.get("manifest_sha256") == manifest_hash(data_dir)
                and set(splits) <= set(m.get("counts", {}))):
            return store_dir
    return build_store(data_dir, store_dir, fc, progress=progress, splits=splits)


class Store:
    """One split of a store, memory-mapped. `batch(idx)` -> dict of numpy arrays [b, ...]."""

    def __init__(self, store_dir: Path, split: str):
        store_dir = Path(store_dir)
        try:
            self.meta = json.loads((store_dir / "meta.json").read_text())
        except (OSError, ValueError):
            raise DataError(f"{store_dir}: not a sample store (no meta.json); build it with `p2dbm dataset`") from None
        self.n = int(self.meta["counts"][split])
        self.fields = {p.stem: np.load(p, mmap_mode="r") for p in sorted((store_dir / split).glob("*.npy"))}
        self.features = FeatureConfig(**self.meta["features"])

    def __len__(self) -> int:
        return self.n

    def batch(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        idx = np.sort(np.asarray(idx))  # sorted reads are sequential on disk
        return {k: np.asarray(v[idx]) for k, v in self.fields.items()}

    def batches(self, batch_size: int, rng: np.random.Generator | None = None,
                subset: np.ndarray | None = None) -> Iterator[dict[str, np.ndarray]]:
        order = np.arange(self.n) if subset is None else np.asarray(subset)
        if rng is not None:
            order = rng.permutation(order)
        for s in range(0, len(order), batch_size):
            yield self.batch(order[s : s + batch_size])
