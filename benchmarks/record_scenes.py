"""Record the fixed set of real SUMO scenes the planner benchmark and the equivalence tests use.

    python benchmarks/record_scenes.py            # writes benchmarks/data/dense_scenes.msgpack

Two sets, from autopilot episodes on seeds >= 100 (never the benchmark's seeds 0-19):
  suite  the densest scenes of the suite as the bridge builds them (50 m observation radius):
         `onramp_then_drop`, the densest scenario (18-20 vehicles in 50 m), and `lane_drop_zipper`
  wide   `onramp_then_drop` with the observation radius widened to 120 m (SUMO's context
         subscription to 130 m, road points to 170 m), so that a scene holds 30+ real vehicles:
         the paper's 30-vehicle load. The model still masks attention beyond 50 m.
The file is msgpack: {"command", "sets": {name: [wire-encoded Scene bytes]}} (no pickle).
Each episode runs in its own process (libsumo: one simulation per process).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fixtures.scenes import DENSE_SCENES as DEFAULT_OUT  # noqa: E402  (read back by fixtures.scenes.recorded_scenes)

# (set, scenario, seed, observation radius m or None = the bridge's own)
EPISODES = [("suite", "onramp_then_drop", 103, None), ("suite", "onramp_then_drop", 102, None),
            ("suite", "lane_drop_zipper", 103, None),
            ("wide", "onramp_then_drop", 103, 120.0), ("wide", "onramp_then_drop", 101, 120.0)]
PER_SET = 8


def _one(scenario: str, seed: int, radius: float | None, out: Path) -> None:
    """Child process: run the episode, write the densest scenes (every 10th tick) to `out`."""
    import msgpack

    from bridge import scene_builder, sumo_world
    from bridge.episode import EpisodeConfig, run_episode
    from planner_service import planners
    from planner_service.wire import encode_scene

    if radius is not None:  # wider observation, for this recording only
        sumo_world.CONTEXT_RADIUS_M = radius + 10.0
        scene_builder.OBS_RADIUS_M = radius
        scene_builder.ROAD_RADIUS_M = radius + 50.0
    grabbed = []

    class Grab:
        def on_scene(self, scene) -> None:
            if scene.seq % 10 == 0 and scene.seq > 0:
                grabbed.append((int(scene.num_vehicles), scene.seq, encode_scene(scene)))

    run_episode(EpisodeConfig(scenario, seed, "autopilot", time_limit_s=60.0), planners.make("autopilot"), [Grab()])
    out.write_bytes(msgpack.packb([list(g) for g in grabbed], use_bin_type=True))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--child", nargs=4, metavar=("SCENARIO", "SEED", "RADIUS", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        sc, seed, radius, out = args.child
        _one(sc, int(seed), None if radius == "none" else float(radius), Path(out))
        return 0
    import tempfile

    import msgpack

    pools: dict[str, list] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, sc, seed, radius) in enumerate(EPISODES):
            part = Path(tmp) / f"{i}.msgpack"
            subprocess.run([sys.executable, __file__, "--child", sc, str(seed), str(radius).lower(), str(part)],
                           check=True, cwd=ROOT)
            pools.setdefault(name, []).extend(msgpack.unpackb(part.read_bytes()))
    sets = {}
    for name, pool in pools.items():
        pool.sort(key=lambda g: -g[0])  # densest first (stable: episode order, then time)
        sets[name] = [g[2] for g in pool[:PER_SET]]
        print(f"{name}: {len(sets[name])} scenes, {pool[PER_SET - 1][0]}-{pool[0][0]} vehicles")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_bytes(msgpack.packb({"command": "python benchmarks/record_scenes.py", "sets": sets}, use_bin_type=True))
    print(f"wrote {args.out} ({args.out.stat().st_size // 1024} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
