"""Training-data collection: episodes of a driver in parallel processes, a Scene every 0.5 s.

Layout of OUT/: train/ and val/ with one file per episode, `<scenario>__s<seed>.scenes`: the
`encode_scene` payloads (msgpack bin objects, concatenated) of every 5th tick (0.5 s), in
order; beside it `<scenario>__s<seed>.targets`, the driver's answer (`encode_target`) to each of
those scenes, in the same order; manifest.json (command, seeds, counts). Crashed and stalled episodes stay in, as in the
paper. Train seeds start at `--seeds` (>= 1000, never the benchmark's 0-19); validation seeds
start at VAL_SEED_OFFSET. An interrupted collection resumes: finished files are kept.

With `variants=True` every episode drives one of [the benchmark route, the scenario's
collection-only variants] (`sumo_scenarios/variants.toml`), drawn from (seed, scenario); its
file is then `<scenario>@<variant>__s<seed>.scenes` and its scenes carry that name. With
several planners (`"autopilot,data_policy"`), episode seed s is driven by planners[s % n].
"""
from __future__ import annotations

import json
import multiprocessing as mp
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

import msgpack
from tqdm import tqdm

from bridge.episode import EpisodeConfig, SumoError, run_episode
from planner_service import planners
from planner_service.wire import encode_scene, encode_target
from sumo_scenarios import variants

SAVE_EVERY_TICKS = 5  # 0.5 s at dt = 0.1 s (reference: --save_rate 5 at 10 FPS)
VAL_SEED_OFFSET = 900_000
MIN_TRAIN_SEED = 1000
TARGETS_SUFFIX = ".targets"  # beside each scenes file: the planner's encode_target payload per saved scene


@dataclass(frozen=True)
class CollectJob:
    planner: str
    scenario: str
    seed: int
    path: Path
    variant: str = ""
    planner_kw: tuple = ()  # (key, value) pairs for planners.make


class _SceneSaver:
    """Keeps every SAVE_EVERY_TICKS-th scene and the planner's answer to it (the target's
    diagnostics: chosen candidate, every candidate's value, the planned ego trajectory: what a
    search knows beyond the logged future, for expert iteration)."""

    def __init__(self) -> None:
        self.payloads: list[bytes] = []
        self.targets: list[bytes] = []

    def on_scene(self, scene) -> None:
        if scene.seq % SAVE_EVERY_TICKS == 0:
            self.payloads.append(encode_scene(scene))

    def on_target(self, scene, target) -> None:
        if scene.seq % SAVE_EVERY_TICKS == 0:
            self.targets.append(encode_target(target))


def collect_job(job: CollectJob) -> tuple[str, int, str, str]:
    """Worker: run one episode, write its scenes file; returns (file name, scenes, outcome,
    why it could not run: SumoError's message, or "")."""
    saver = _SceneSaver()
    try:
        scen = variants.load(job.scenario, job.variant)
        planner = planners.make(job.planner, **dict(job.planner_kw))
        r = run_episode(EpisodeConfig(job.scenario, job.seed, job.planner), planner, [saver],
                        scenario=scen)
        outcome, why = r.outcome, ""
    except SumoError as e:  # e.g. the ego's start stayed blocked: the episode is kept, empty
        outcome, why = "error", str(e)
    job.path.parent.mkdir(parents=True, exist_ok=True)
    if len(saver.targets) == len(saver.payloads):  # the targets first: a scenes file is the "done" mark
        _write_stream(job.path.with_suffix(TARGETS_SUFFIX), saver.targets)
    _write_stream(job.path, saver.payloads)
    return job.path.name, len(saver.payloads), outcome, why


def _write_stream(path: Path, payloads: list[bytes]) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("wb") as f:
        for p in payloads:
            f.write(msgpack.packb(p, use_bin_type=True))
    tmp.replace(path)


def count_scenes(path: Path) -> int:
    with path.open("rb") as f:
        return sum(1 for _ in msgpack.Unpacker(f, max_buffer_size=64 << 20))


def _jobs(planner: str, scenarios: list[str], first_seed: int, folder: Path, use_variants: bool = False,
          planner_kw: tuple = ()):
    drivers = planner.split(",")
    seed = first_seed
    while True:  # round-robin over scenarios so every scenario gets its share
        for s in scenarios:
            v = variants.draw(s, seed) if use_variants else ""
            name = f"{s}{variants.SEP}{v}" if v else Path(s).name  # a scenario folder: its name
            yield CollectJob(drivers[seed % len(drivers)], s, seed, folder / f"{name}__s{seed}.scenes", v,
                             planner_kw)
        seed += 1


def collect_split(planner: str, scenarios: list[str], first_seed: int, samples: int, folder: Path, workers: int,
                  desc: str, use_variants: bool = False, planner_kw: tuple = ()) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    have = {p.name: count_scenes(p) for p in folder.glob("*.scenes")}
    total = sum(have.values())
    outcomes: dict[str, int] = {}
    errors: dict[str, int] = {}  # why episodes could not run, by the message's first clause
    bar = tqdm(total=samples, initial=min(total, samples), desc=desc, unit="scene", dynamic_ncols=True, file=sys.stderr)
    gen = _jobs(planner, scenarios, first_seed, folder, use_variants, planner_kw)
    seeds_used: set[int] = set()
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=ctx) as pool:
        futs: dict = {}

        def submit_more() -> None:
            while len(futs) < 2 * max(1, workers) and total < samples:
                job = next(gen)
                if job.path.name in have:
                    seeds_used.add(job.seed)
                    continue
                futs[pool.submit(collect_job, job)] = job
                seeds_used.add(job.seed)

        submit_more()
        while futs:
            done, _ = wait(futs, return_when=FIRST_COMPLETED)
            for f in done:
                futs.pop(f)
                name, n, outcome, why = f.result()
                if why:
                    reason = why.split(":")[0]
                    errors[reason] = errors.get(reason, 0) + 1
                have[name] = n
                total += n
                outcomes[outcome] = outcomes.get(outcome, 0) + 1
                bar.update(min(n, max(0, samples - bar.n)))
                bar.set_postfix(outcomes)
            submit_more()
    bar.close()
    for why, n in sorted(errors.items(), key=lambda kv: -kv[1]):
        print(f"{desc}: {n} episode(s) could not run ({why}); kept as empty files, the next seeds fill in",
              file=sys.stderr)
    seeds_used |= {int(n.rsplit("__s", 1)[1].split(".")[0]) for n in have}  # also those of earlier runs
    return {"scenes": total, "episodes": len(have), "seeds": [min(seeds_used), max(seeds_used)] if seeds_used else [],
            "outcomes_this_run": outcomes, "errors_this_run": errors}


def collect(planner: str, scenarios: list[str], first_seed: int, samples: int, val_samples: int, out: Path,
            workers: int, command: str, use_variants: bool = False, planner_kw: tuple = ()) -> dict:
    if first_seed < MIN_TRAIN_SEED:
        raise ValueError(f"collection seeds must start at >= {MIN_TRAIN_SEED}: 0-19 are the benchmark")
    manifest = {"command": command, "planner": planner, "scenarios": scenarios, "save_every_ticks": SAVE_EVERY_TICKS,
                "dt_s": 0.1 * SAVE_EVERY_TICKS, "variants": use_variants,
                "planner_kw": dict(planner_kw)}
    manifest["train"] = collect_split(planner, scenarios, first_seed, samples, out / "train", workers, "train",
                                      use_variants, planner_kw)
    manifest["val"] = collect_split(planner, scenarios, VAL_SEED_OFFSET + first_seed, val_samples, out / "val",
                                    workers, "val", use_variants, planner_kw)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest
