"""A planners x scenarios x seeds grid, one SUMO per worker process, resumable.

Backends: a pool of spawned processes (default) or Ray (one task per episode). Planners run
inside the workers (`Job.zenoh` None) or are served over Zenoh (`served_planners` makes sure
every name is alive, starting `p2dbm serve` for registered planners that are not).

Layout of OUT/: episodes/<planner>/<scenario>/s<seed>/episode.json (written as each episode
ends; a sweep started again skips the finished ones), results.csv (one row per episode),
summary.md and summary.png (bridge.summary).
"""
from __future__ import annotations

import contextlib
import csv
import json
import multiprocessing as mp
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from tqdm import tqdm

from bridge import client
from bridge.ego import EgoParams
from bridge.episode import SUMO_PLANNER, EpisodeConfig, SumoError, run_episode, write_episode
from bridge.stats import EpisodeStats
from bridge.summary import summarize
from planner_service import planners

CSV_FIELDS = ("planner", "scenario", "seed", "outcome", "sim_time_s", "distance_m", "mean_speed_mps",
              "min_gap_m", "conflict_ttc_s", "conflict_gap_m", "latency_ms_p50", "latency_ms_p99", "detail")
SCORE_FIELDS = ("driving_score", "route_completion", "infraction_penalty",
                *(f"n_{k}" for k in ("collision_pedestrian", "collision_vehicle", "collision_static", "red_light",
                                     "stop_sign")))
"""results.csv's route-scoring columns (bridge/route_score.py), written only when some episode has a score."""
RATE_COLUMNS = ("success", "static", "crash", "offroad", "timeout")
BACKENDS = ("process", "ray")
REMOTE_TIMEOUT_S = 60.0
"""eval's default wait for one target of a served planner before calling it hung (`p2dbm run`'s
is 10 s). A searching planner's replan is 1-3 s of CPU here (cvae: 8 model passes over K*N
rollouts); on this 2-core machine at load 10, or at nice 10, that is over 10 s of wall time,
and the episode ended planner_unavailable ("unresponsive"). A dead or stopped planner is still
noticed within the 1 s link lease."""
SPAWN_TIMEOUT_S = 300.0  # a spawned learned planner imports torch and loads its checkpoint (slow on a busy machine)


@dataclass(frozen=True)
class ZenohLink:
    """How a worker reaches the served planners: namespace, and --connect endpoints (a Zenoh
    router) or () for the local loopback topology."""

    namespace: str
    connect: tuple[str, ...] = ()
    timeout_s: float = REMOTE_TIMEOUT_S  # a served planner silent this long is hung


@dataclass(frozen=True)
class Job:
    planner: str
    scenario: str
    seed: int
    out_dir: Path
    time_limit_s: float | None = None
    checkpoint: str | None = None
    planner_kw: tuple[tuple[str, object], ...] = ()
    zenoh: ZenohLink | None = None  # None: the planner runs inside the worker process
    feedforward: bool = True  # the PID stage's plan feed-forward (EgoParams.accel_feedforward; off: an ablation)

    @property
    def path(self) -> Path:
        # a scenario folder (sumo_scenarios.select gives its path) goes by the folder's name
        return self.out_dir / "episodes" / self.planner / Path(self.scenario).name / f"s{self.seed}" / "episode.json"


def episode(job: Job) -> dict:
    """Run one job's episode and return its result (not written). In a fresh process (one
    libsumo simulation at a time): a spawned pool worker or a Ray worker."""
    cfg = EpisodeConfig(scenario=job.scenario, seed=job.seed, planner=job.planner, time_limit_s=job.time_limit_s,
                        ego=EgoParams(accel_feedforward=job.feedforward))
    stats = EpisodeStats()
    try:
        if job.planner == SUMO_PLANNER:
            result = _as_dict(run_episode(cfg, None, [stats]))
        elif job.zenoh is None:
            kw = dict(job.planner_kw, **({"checkpoint": job.checkpoint} if job.checkpoint else {}))
            result = _as_dict(run_episode(cfg, planners.make(job.planner, **kw), [stats]))
        else:
            result = _remote_episode(job, cfg, stats)
    except SumoError as e:
        return error_result(job, str(e))
    result["stats"] = stats.summary()
    return result


def _as_dict(result) -> dict:
    return result.to_dict() if hasattr(result, "to_dict") else result


def _remote_episode(job: Job, cfg, stats) -> dict:
    """The episode against a served planner (alive by that name; never spawned here: the
    grid's parent process serves the planners, see `served_planners`)."""
    ccfg = client.ClientConfig(planner=job.planner, namespace=job.zenoh.namespace, connect=job.zenoh.connect,
                               spawn=False, discover_s=10.0, monitor=False, checkpoint=job.checkpoint,
                               timeout_s=job.zenoh.timeout_s, first_timeout_s=max(120.0, job.zenoh.timeout_s),
                               planner_kw=job.planner_kw)
    try:
        link = client.Link(ccfg)
    except client.PlannerUnavailable as e:
        return error_result(job, f"zenoh: {e}")
    try:
        with client.open_remote_planner(ccfg, link) as planner:
            result = _as_dict(run_episode(cfg, planner, [stats]))
            result["config"]["planner"] = planner.final_info()
    except client.PlannerUnavailable as e:
        return error_result(job, str(e))
    except client.PlannerError as e:  # the planner rejected a scene: this episode is an error, the grid goes on
        return error_result(job, str(e))
    finally:
        link.close()
    return result


def run_job(job: Job) -> dict:
    """Process-pool entry point: run the episode and write its episode.json."""
    result = episode(job)
    write_episode(result, job.path.parent)
    return result


@contextlib.contextmanager
def served_planners(names: list[str], zenoh: ZenohLink, checkpoint: str | None = None,
                    planner_kw: tuple[tuple[str, object], ...] = (), spawn: bool = True) -> Iterator[list[str]]:
    """Make sure a planner of every name is alive over Zenoh for the grid: alive ones are used,
    registered ones that are not alive are started (`p2dbm serve`, stopped at the end).
    Yields the names it started. PlannerUnavailable (one line) if a name cannot be served."""
    link = None
    spawned: list = []
    started: list[str] = []
    try:
        for name in names:
            ccfg = client.ClientConfig(planner=name, namespace=zenoh.namespace, connect=zenoh.connect,
                                       spawn=spawn, monitor=False, checkpoint=checkpoint, planner_kw=planner_kw)
            if link is None:
                link = client.Link(ccfg)
                link.discovery.settle(link.session, link.endpoints)
            child = client.find_or_spawn(link.session, link.discovery, name, link.namespace, link.endpoints.reachable,
                                         spawn=spawn, serve_args=ccfg.serve_args(), spawn_timeout_s=SPAWN_TIMEOUT_S)
            if child is not None:
                spawned.append(child)
                started.append(name)
        yield started
    finally:
        for child in spawned:
            child.stop()
        if link is not None:
            link.close()


def parse_seeds(spec: str) -> list[int]:
    """'0-19' or '0,3,5-7' -> sorted unique ints."""
    out: set[int] = set()
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = part.split("-", 1)
            lo, hi = int(a), int(b)
            if hi < lo:
                raise ValueError(f"bad seed range {part!r}")
            out.update(range(lo, hi + 1))
        else:
            out.add(int(part))
    if not out or min(out) < 0:
        raise ValueError(f"seeds {spec!r}: give non-negative integers like 0-19 or 0,2,5")
    return sorted(out)


def run_grid(jobs: list[Job], workers: int, progress: bool = True, backend: str = "process",
             ray_address: str | None = None) -> list[dict]:
    """Run the jobs not finished yet; return every job's result (finished ones read from disk).
    backend "process": a pool of spawned processes; "ray": one Ray task per episode
    (`ray.init()` on this machine with `workers` CPUs, or the cluster at `ray_address`)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r}; valid: {', '.join(BACKENDS)}")
    todo = [j for j in jobs if not j.path.exists()]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="episodes", unit="ep", disable=not progress,
               dynamic_ncols=True)
    tally: Counter[str] = Counter()
    ctx = mp.get_context("spawn")  # never fork: a parent may hold a Zenoh session

    def finished(r: dict) -> None:
        tally[r["outcome"]] += 1
        bar.update(1)
        bar.set_postfix({k: tally[k] for k in ("success", "static", "crash") if tally[k]})

    if backend == "ray":
        _run_ray(todo, workers, ray_address, finished)
        bar.close()
        return [json.loads(j.path.read_text()) for j in jobs if j.path.exists()]
    broken = False
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=ctx) as pool:
        futs = [pool.submit(run_job, j) for j in todo]
        try:
            for f in as_completed(futs):
                finished(f.result())
        except BrokenProcessPool:
            broken = True  # a worker died (e.g. a SUMO segfault); every unfinished future fails with it
    if broken:
        # which episode killed the pool is unknown: run the unfinished ones one by one, each in
        # its own process, so that only the culprit is recorded as an error
        for job in (j for j in todo if not j.path.exists()):
            with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as solo:
                try:
                    finished(solo.submit(run_job, job).result())
                except BrokenProcessPool:
                    finished(_write_error(job, "its worker process died (e.g. SUMO crashed)"))
    bar.close()
    return [json.loads(j.path.read_text()) for j in jobs if j.path.exists()]


def _run_ray(todo: list[Job], workers: int, address: str | None, finished) -> None:
    """One Ray task per episode; this process writes every episode.json as its result arrives
    (so workers on other machines need no shared folder)."""
    import ray  # lazy: ray is optional (the ray extra), only for --backend ray

    started = not ray.is_initialized()
    if started:
        kw = {"address": address} if address else {"num_cpus": max(1, workers), "include_dashboard": False}
        ray.init(log_to_driver=False, configure_logging=False, **kw)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(episode)
        pending = {task.remote(j): j for j in todo}
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayError as e:  # the task's process died, or it raised
                result = error_result(job, f"ray task failed: {str(e).splitlines()[0][:200]}")
            write_episode(result, job.path.parent)
            finished(result)
    finally:
        if started:
            ray.shutdown()


def error_result(job: Job, detail: str) -> dict:
    """An episode that could not run (SUMO refused it, its worker kept dying, its planner was
    not reachable): outcome error."""
    return {"scenario": job.scenario, "seed": job.seed, "planner": job.planner, "outcome": "error",
            "detail": detail, "sim_time_s": 0.0, "distance_m": 0.0, "mean_speed_mps": 0.0, "wall": {}}


def _write_error(job: Job, detail: str) -> dict:
    result = error_result(job, detail)
    write_episode(result, job.path.parent)
    return result


def write_results(results: list[dict], out_dir: Path) -> tuple[Path, Path]:
    """results.csv (one row per episode), summary.md and summary.png (bridge.summary)."""
    rows = sorted(results, key=lambda r: (r["planner"], r["scenario"], r["seed"]))
    csv_path = out_dir / "results.csv"
    scored = any(r.get("score") for r in rows)
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS[:-1] + (SCORE_FIELDS if scored else ()) + CSV_FIELDS[-1:])
        w.writeheader()
        for r in rows:
            wall, stats = r.get("wall", {}), r.get("stats") or {}
            w.writerow({"planner": r["planner"], "scenario": r["scenario"], "seed": r["seed"], "outcome": r["outcome"],
                        "sim_time_s": r["sim_time_s"], "distance_m": r["distance_m"],
                        "mean_speed_mps": r["mean_speed_mps"], "min_gap_m": _blank(stats.get("min_gap_m")),
                        "conflict_ttc_s": _conflict(stats, "conflict_ttc_s"),
                        "conflict_gap_m": _conflict(stats, "conflict_gap_m"),
                        "latency_ms_p50": wall.get("latency_ms_p50", ""),
                        "latency_ms_p99": wall.get("latency_ms_p99", ""), "detail": r.get("detail", ""),
                        **(_score_cells(r.get("score")) if scored else {})})
    md_path, _, _ = summarize([csv_path], out_dir, title=f"Outcome summary: {out_dir}")
    return csv_path, md_path


def _score_cells(score: dict | None) -> dict:
    """A route-scored episode's results.csv cells; blank for one without a score (an error, a suite episode)."""
    if not score:
        return {k: "" for k in SCORE_FIELDS}
    return {"driving_score": score["driving_score"], "route_completion": score["route_completion"],
            "infraction_penalty": score["infraction_penalty"],
            **{f"n_{k}": n for k, n in score["infractions"].items() if f"n_{k}" in SCORE_FIELDS}}


def _blank(v: object) -> object:
    return "" if v is None else v


def _conflict(stats: dict, key: str) -> object:
    """A conflict statistic for results.csv: blank if the episode was run before it existed,
    inf if the episode had no conflict (bridge.stats)."""
    return "" if key not in stats else "inf" if stats[key] is None else stats[key]
