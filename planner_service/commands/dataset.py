"""`p2dbm dataset`: featurize a collection into the memory-mapped sample store (optional:
`p2dbm train` builds it on first use)."""
from __future__ import annotations

import argparse
from pathlib import Path

from planner_service.data.episodes import DataError
from planner_service.data.store import Store, ensure_store
from planner_service.errors import UserError
from planner_service.model.config import FeatureConfig


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, help="collection dir (output of p2dbm collect)")
    p.add_argument("--out", type=Path, help="store dir (default DATA/samples-<hash of the feature config>)")
    p.add_argument("--route-points", type=int, help="as `p2dbm train --route-points` (default 4)")
    p.add_argument("--route-stride", type=int, help="as `p2dbm train --route-stride` (default 5)")


def main(args: argparse.Namespace) -> int:
    kw = {k: v for k, v in (("route_points", args.route_points), ("route_stride", args.route_stride)) if v is not None}
    try:
        sdir = ensure_store(args.data, FeatureConfig(**kw), args.out)
    except (DataError, ValueError) as e:
        raise UserError(str(e)) from None
    print(f"{sdir}: train {len(Store(sdir, 'train'))}, val {len(Store(sdir, 'val'))} samples")
    return 0
