"""A planners x scenarios x seeds grid in parallel processes (one SUMO each), resumable.

Layout of OUT/: episodes/<planner>/<scenario>/s<seed>/episode.json (written as each episode
ends; a sweep started again skips the finished ones), results.csv (one row per episode) and
summary.md (outcome rates per planner, overall and per scenario).
"""
from __future__ import annotations

import csv
import json
import multiprocessing as mp
from collections import Counter, defaultdict
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from bridge.rules import OUTCOMES

CSV_FIELDS = ("planner", "scenario", "seed", "outcome", "sim_time_s", "distance_m", "mean_speed_mps",
              "latency_ms_p50", "latency_ms_p99", "detail")
RATE_COLUMNS = ("success", "static", "crash", "offroad", "timeout")


@dataclass(frozen=True)
class Job:
    planner: str
    scenario: str
    seed: int
    out_dir: Path
    time_limit_s: float | None = None
    checkpoint: str | None = None
    planner_kw: tuple[tuple[str, object], ...] = ()

    @property
    def path(self) -> Path:
        return self.out_dir / "episodes" / self.planner / self.scenario / f"s{self.seed}" / "episode.json"


def run_job(job: Job) -> dict:
    """Worker entry point (a fresh spawned process; one libsumo simulation at a time)."""
    from bridge.episode import SUMO_PLANNER, EpisodeConfig, SumoError, run_episode, write_episode  # noqa: PLC0415
    from planner_service import planners  # noqa: PLC0415

    planner = None
    if job.planner != SUMO_PLANNER:
        kw = dict(job.planner_kw, **({"checkpoint": job.checkpoint} if job.checkpoint else {}))
        planner = planners.make(job.planner, **kw)
    cfg = EpisodeConfig(scenario=job.scenario, seed=job.seed, planner=job.planner, time_limit_s=job.time_limit_s)
    try:
        result = run_episode(cfg, planner)
    except SumoError as e:
        return _write_episode_error(job, str(e))
    write_episode(result, job.path.parent)
    return result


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


def run_grid(jobs: list[Job], workers: int, progress: bool = True) -> list[dict]:
    """Run the jobs not finished yet; return every job's result (finished ones read from disk)."""
    todo = [j for j in jobs if not j.path.exists()]
    from tqdm import tqdm  # noqa: PLC0415

    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="episodes", unit="ep", disable=not progress,
               dynamic_ncols=True)
    tally: Counter[str] = Counter()
    ctx = mp.get_context("spawn")  # never fork: a parent may hold a Zenoh session

    def finished(r: dict) -> None:
        tally[r["outcome"]] += 1
        bar.update(1)
        bar.set_postfix({k: tally[k] for k in ("success", "static", "crash") if tally[k]})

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
                    finished(_write_episode_error(job, "its worker process died (e.g. SUMO crashed)"))
    bar.close()
    return [json.loads(j.path.read_text()) for j in jobs if j.path.exists()]


def _write_episode_error(job: Job, detail: str) -> dict:
    """An episode that could not run (SUMO refused it, or its worker kept dying): outcome error."""
    from bridge.episode import write_episode  # noqa: PLC0415

    result = {"scenario": job.scenario, "seed": job.seed, "planner": job.planner, "outcome": "error",
              "detail": detail, "sim_time_s": 0.0, "distance_m": 0.0, "mean_speed_mps": 0.0, "wall": {}}
    write_episode(result, job.path.parent)
    return result


def write_results(results: list[dict], out_dir: Path) -> tuple[Path, Path]:
    rows = sorted(results, key=lambda r: (r["planner"], r["scenario"], r["seed"]))
    csv_path = out_dir / "results.csv"
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        for r in rows:
            wall = r.get("wall", {})
            w.writerow({"planner": r["planner"], "scenario": r["scenario"], "seed": r["seed"], "outcome": r["outcome"],
                        "sim_time_s": r["sim_time_s"], "distance_m": r["distance_m"],
                        "mean_speed_mps": r["mean_speed_mps"], "latency_ms_p50": wall.get("latency_ms_p50", ""),
                        "latency_ms_p99": wall.get("latency_ms_p99", ""), "detail": r.get("detail", "")})
    md_path = out_dir / "summary.md"
    md_path.write_text(summary_markdown(rows))
    return csv_path, md_path


def _rates(rs: list[dict]) -> dict[str, float]:
    c = Counter(r["outcome"] for r in rs)
    n = max(len(rs), 1)
    rates = {k: 100.0 * c[k] / n for k in RATE_COLUMNS}
    rates["other"] = 100.0 * sum(v for k, v in c.items() if k not in RATE_COLUMNS) / n
    return rates


def summary_markdown(rows: list[dict]) -> str:
    by_planner: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_planner[r["planner"]].append(r)
    lines = ["# Outcome summary", "", "Rates in % of episodes. `other` = planner_unavailable or error.", "",
             "## Overall", "", "| planner | episodes | success | static | crash | offroad | timeout | other | mean speed km/h |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for p, rs in sorted(by_planner.items()):
        q = _rates(rs)
        speed = 3.6 * sum(r["mean_speed_mps"] for r in rs) / max(len(rs), 1)
        lines.append(f"| {p} | {len(rs)} | " + " | ".join(f"{q[k]:.1f}" for k in (*RATE_COLUMNS, "other")) + f" | {speed:.1f} |")
    scenarios = sorted({r["scenario"] for r in rows})
    lines += ["", "## Per scenario (success / static / crash %)", "",
              "| scenario | " + " | ".join(sorted(by_planner)) + " |", "|---|" + "---:|" * len(by_planner)]
    for s in scenarios:
        cells = []
        for p in sorted(by_planner):
            rs = [r for r in by_planner[p] if r["scenario"] == s]
            q = _rates(rs)
            cells.append(f"{q['success']:.0f} / {q['static']:.0f} / {q['crash']:.0f}" if rs else "-")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    other = [o for o in OUTCOMES if o not in RATE_COLUMNS]
    lines += ["", f"Outcomes: {', '.join(RATE_COLUMNS)}; also counted under other: {', '.join(other)}, error.", ""]
    return "\n".join(lines)
