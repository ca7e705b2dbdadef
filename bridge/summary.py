"""The benchmark summary in the form of the paper's Table I, from results.csv files.

    p2dbm summarize results/benchmark/*/ --out results/benchmark

summary.md: per planner success / static / crash / offroad / timeout in % with the standard
error across traffic seeds (each seed's rate over its scenarios; the paper's errors are
across 3 model seeds), the paper's CARLA numbers beside ours, the per-scenario breakdown and
episode statistics (mean speed, time to goal, closest gap, minimum TTC, planner latency);
summary.png: a grouped bar chart of the same rates (matplotlib, if installed).
"""
from __future__ import annotations

import csv
import math
import statistics
from collections import Counter, defaultdict
from pathlib import Path

RATES = ("success", "static", "crash", "offroad", "timeout")
PAPER_TABLE_I = {  # planner -> (row name in the paper, success, its se, static, se, crash, se); CARLA merges
    "p2dbm": ("Ours", 96.5, 1.8, 2.2, 1.0, 1.2, 0.8),
    "open_loop": ("Open-Loop", 78.3, 2.1, 20.5, 2.3, 1.2, 0.2),
    "il": ("Multimodal IL", 50.2, 1.0, 46.5, 1.5, 3.3, 0.6),
    "il_unimodal": ("Unimodal IL", 51.8, 1.6, 46.3, 2.0, 1.8, 1.0),
    "cvae": ("Continuous Latents", 71.8, 0.8, 24.3, 1.4, 3.8, 0.6),
    "data_policy": ("Data Policy", 68.0, None, 12.5, None, 19.5, None),
    "autopilot": ("Autopilot", 85.5, None, 1.5, None, 13.0, None),
}
PAPER_TABLE_II = {  # planner -> (row name in the paper, DS, se, RC, se, IP, se); CARLA Longest6, 36 routes x 5 seeds
    "p2dbm": ("P2DBM", 51.0, 1.2, 89.2, 1.7, 0.582, 0.010),
    "autopilot": ("autopilot", 44.6, 1.6, 84.0, 1.1, 0.546, 0.040),
    "plant": ("PlanT", 37.1, 1.4, 86.1, 1.5, 0.457, 0.017),
    "il": ("multimodal IL", 48.4, 2.6, 83.3, 2.1, 0.603, 0.021),
}
SCORE_KEYS = ("driving_score", "route_completion", "infraction_penalty")
INFRACTION_KEYS = ("collision_pedestrian", "collision_vehicle", "collision_static", "red_light", "stop_sign")
CONFLICT_KEYS = ("conflict_ttc_s", "conflict_gap_m")
ORDER = ("p2dbm", "p2dbm_route", "open_loop", "il", "il_unimodal", "cvae", "pdm", "autopilot", "data_policy", "sumo")


def _num(v: str, inf_ok: bool = False) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) or (inf_ok and x == math.inf) else None


def load_rows(paths: list[Path]) -> tuple[list[dict], list[str]]:
    """Rows of every results.csv under `paths` (a file, a folder holding one, or a folder whose
    subfolders hold one; a folder without one is noted and skipped). A (planner, scenario,
    seed) seen twice keeps its first row. -> (rows, notes); ValueError (one line) if there is
    no results.csv at all."""
    files: list[Path] = []
    notes: list[str] = []
    for p in paths:
        p = Path(p)
        if p.is_file():
            files.append(p)
        elif (p / "results.csv").is_file():
            files.append(p / "results.csv")
        elif p.is_dir() and sorted(p.glob("*/results.csv")):
            files += sorted(p.glob("*/results.csv"))
        else:
            notes.append(f"{p}: no results.csv there (yet), skipped")
    if not files:
        raise ValueError(f"no results.csv in {', '.join(map(str, paths))} (run `p2dbm eval --out DIR` first)")
    rows, seen = [], set()
    for f in files:
        with f.open(newline="") as fh:
            for r in csv.DictReader(fh):
                if not {"planner", "scenario", "seed", "outcome"} <= set(r):
                    raise ValueError(f"{f}: not a results.csv of `p2dbm eval` (columns {', '.join(r)})")
                key = (r["planner"], r["scenario"], int(r["seed"]))
                if key in seen:
                    notes.append(f"{f}: {key} already read, skipped")
                    continue
                seen.add(key)
                rows.append({"planner": r["planner"], "scenario": r["scenario"], "seed": int(r["seed"]),
                             "outcome": r["outcome"], **{k: _num(r.get(k, "")) for k in
                                                          ("sim_time_s", "mean_speed_mps", "min_gap_m",
                                                           "latency_ms_p50", "latency_ms_p99")},
                             # inf: no conflict in the episode; None: run before the statistic existed
                             **{k: _num(r.get(k, ""), inf_ok=True) for k in CONFLICT_KEYS},
                             # route scoring (town routes); None: an outcome-scored episode
                             **{k: _num(r.get(k, "")) for k in (*SCORE_KEYS, *(f"n_{k}" for k in INFRACTION_KEYS))}})
    return rows, notes


def planner_order(names) -> list[str]:
    names = set(names)
    return [p for p in ORDER if p in names] + sorted(names - set(ORDER))


def rates_with_se(rows: list[dict]) -> dict[str, tuple[float, float]]:
    """outcome -> (rate %, standard error % across seeds); 'other' = anything else."""
    by_seed: dict[int, list[str]] = defaultdict(list)
    for r in rows:
        by_seed[r["seed"]].append(r["outcome"])
    out = {}
    for k in (*RATES, "other"):
        per_seed = []
        for outcomes in by_seed.values():
            n = sum(1 for o in outcomes if (o == k if k != "other" else o not in RATES))
            per_seed.append(100.0 * n / len(outcomes))
        total = sum(1 for r in rows if (r["outcome"] == k if k != "other" else r["outcome"] not in RATES))
        se = statistics.stdev(per_seed) / math.sqrt(len(per_seed)) if len(per_seed) > 1 else float("nan")
        out[k] = (100.0 * total / max(len(rows), 1), se)
    return out


def _median(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def _fmt(x: float | None, nd: int = 1) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def summary_markdown(rows: list[dict], title: str = "Benchmark summary") -> str:
    by_p: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_p[r["planner"]].append(r)
    order = planner_order(by_p)
    seeds = sorted({r["seed"] for r in rows})
    scen = sorted({r["scenario"] for r in rows})
    lines = [f"# {title}", "", *driving_score_markdown(rows),
             f"{len(rows)} episodes; {len(scen)} scenarios; seeds {_seed_text(seeds)}. Rates in % of episodes, "
             "± the standard error across traffic seeds (each seed's rate over its scenarios). The paper's numbers "
             "(Table I, CARLA merges) are ± the standard error across 3 model seeds; `other` = planner_unavailable "
             "or error.", "",
             "## Outcomes (Table I)", "",
             "| planner | episodes | success | static | crash | offroad | timeout | other | paper: success / static / crash |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for p in order:
        q = rates_with_se(by_p[p])
        cells = [f"{q[k][0]:.1f} ± {_fmt(q[k][1])}" for k in (*RATES,)] + [f"{q['other'][0]:.1f}"]
        lines.append(f"| `{p}` | {len(by_p[p])} | " + " | ".join(cells) + f" | {_paper_cell(p)} |")
    lines += ["", "## Episode statistics", "",
              "Mean speed over all episodes; time to goal over successful ones; closest gap: box to box, to any "
              "vehicle within 30 m (the median over episodes of each episode's minimum). A conflict is a vehicle or "
              "pedestrian whose box would overlap the ego's within 5 s if both kept speed and heading; TTC: the time "
              "until that overlap (exact for boxes at constant velocity, 0 in contact); min TTC and conflict gap: the "
              "median over episodes of each episode's smallest TTC and its closest gap to a conflicting road user "
              "(`> 5`: half the episodes had no conflict); `TTC < 1 s`: episodes whose smallest TTC fell below 1 s; "
              "`–` in these three columns: the row's episodes were run before the statistic existed (n: episodes "
              "with it). Latency: the median over episodes of each episode's p50 and p99 (ms, wall clock, this "
              "machine).", "",
              "| planner | mean speed km/h | time to goal s | closest gap m | min TTC s | conflict gap m | TTC < 1 s % (n) "
              "| latency p50 ms | latency p99 ms |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for p in order:
        rs = by_p[p]
        speeds = [r["mean_speed_mps"] for r in rs if r["mean_speed_mps"] is not None]
        ttg = [r["sim_time_s"] for r in rs if r["outcome"] == "success" and r["sim_time_s"] is not None]
        ttc = [r["conflict_ttc_s"] for r in rs if r.get("conflict_ttc_s") is not None]
        low = f"{100.0 * sum(1 for x in ttc if x < 1.0) / len(ttc):.1f} ({len(ttc)})" if ttc else "–"
        lat = [r["latency_ms_p50"] for r in rs if r["latency_ms_p50"]]  # 0 / blank: no planner was asked (sumo)
        lat99 = [r["latency_ms_p99"] for r in rs if r["latency_ms_p99"]]
        lines.append(f"| `{p}` | {_fmt(3.6 * statistics.mean(speeds) if speeds else None)} | "
                     f"{_fmt(statistics.mean(ttg) if ttg else None)} | {_fmt(_median([r['min_gap_m'] for r in rs]), 2)} | "
                     f"{_conflict_cell(ttc)} | {_conflict_cell([r.get('conflict_gap_m') for r in rs])} | {low} | "
                     f"{_fmt(_median(lat), 2)} | {_fmt(_median(lat99), 2)} |")
    lines += ["", "## Per scenario (success / static / crash %)", "",
              "| scenario | " + " | ".join(f"`{p}`" for p in order) + " |", "|---|" + "---:|" * len(order)]
    for s in scen:
        cells = []
        for p in order:
            rs = [r for r in by_p[p] if r["scenario"] == s]
            c = Counter(r["outcome"] for r in rs)
            cells.append(" / ".join(f"{100.0 * c[k] / len(rs):.0f}" for k in ("success", "static", "crash")) if rs else "–")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def mean_with_se(rows: list[dict], key: str) -> tuple[float, float]:
    """(mean over episodes, standard error across seeds of each seed's mean over its episodes)."""
    by_seed: dict[int, list[float]] = defaultdict(list)
    for r in rows:
        by_seed[r["seed"]].append(r[key])
    per_seed = [statistics.mean(v) for v in by_seed.values()]
    se = statistics.stdev(per_seed) / math.sqrt(len(per_seed)) if len(per_seed) > 1 else float("nan")
    return statistics.mean(r[key] for r in rows), se


def driving_score_markdown(rows: list[dict]) -> list[str]:
    """Table II's form for the route-scored episodes among rows (town routes); [] if none."""
    scored = [r for r in rows if r.get("driving_score") is not None]
    if not scored:
        return []
    by_p: dict[str, list[dict]] = defaultdict(list)
    for r in scored:
        by_p[r["planner"]].append(r)
    routes = sorted({r["scenario"] for r in scored})
    seeds = sorted({r["seed"] for r in scored})
    out = ["## Driving score (Table II)", "",
           f"{len(scored)} route-scored episodes; {len(routes)} routes; seeds {_seed_text(seeds)}. DS = RC x IP "
           "(bridge/route_score.py): RC, the share of the route driven, %; IP, the product of the Leaderboard's "
           "coefficients per infraction (pedestrian 0.50, vehicle 0.60, static 0.65, red light 0.70, stop sign 0.80); "
           "means over episodes ± the standard error across seeds. Infractions: counts over all episodes. The "
           "paper's numbers are CARLA Longest6 (36 routes x 5 seeds).", "",
           "| planner | episodes | DS | RC | IP | ped. | veh. | static | red light | stop sign | "
           "paper: DS / RC / IP |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for p in planner_order(by_p):
        rs = by_p[p]
        cells = []
        for k, nd in zip(SCORE_KEYS, (1, 1, 3)):
            m, se = mean_with_se(rs, k)
            cells.append(f"{m:.{nd}f} ± {_fmt(se, nd)}")
        counts = [str(int(sum(r.get(f"n_{k}") or 0 for r in rs))) for k in INFRACTION_KEYS]
        out.append(f"| `{p}` | {len(rs)} | " + " | ".join(cells + counts) + f" | {_paper_ii_cell(p)} |")
    return out + [""]


def _paper_ii_cell(p: str) -> str:
    if p not in PAPER_TABLE_II:
        return "–"
    name, ds, ds_se, rc, rc_se, ip, ip_se = PAPER_TABLE_II[p]
    return f"{ds:.1f} ± {ds_se:.1f} / {rc:.1f} ± {rc_se:.1f} / {ip:.3f} ± {ip_se:.3f} ({name})"


def _conflict_cell(xs: list[float | None]) -> str:
    m = _median(xs)
    return "> 5" if m == math.inf else _fmt(m, 2)


def _seed_text(seeds: list[int]) -> str:
    if not seeds:
        return "none"
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}–{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ", ".join(map(str, seeds))


def _paper_cell(p: str) -> str:
    if p not in PAPER_TABLE_I:
        return "–"
    name, *v = PAPER_TABLE_I[p]
    parts = [f"{v[i]:.1f}" + (f" ± {v[i + 1]:.1f}" if v[i + 1] is not None else "") for i in (0, 2, 4)]
    return f"{' / '.join(parts)} ({name})"


def bar_chart(rows: list[dict], path: Path, title: str = "") -> Path | None:
    """Grouped bars (outcome rates ± SE per planner; the paper's success / static / crash as
    black ticks where it has the planner). None if matplotlib is not installed."""
    try:
        import matplotlib  # lazy: matplotlib is optional (the planner extra; 1 s to import), only for the chart

        matplotlib.use("Agg")
        from matplotlib import pyplot as plt  # lazy: after matplotlib.use
    except ImportError:
        return None
    by_p: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_p[r["planner"]].append(r)
    order = planner_order(by_p)
    colours = {"success": "#3a9a4a", "static": "#e0a030", "crash": "#d04040", "offroad": "#8060c0", "timeout": "#7090a0"}
    width = 0.8 / len(RATES)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(order) + 2), 4.2), dpi=110)
    paper_label = True
    for i, p in enumerate(order):
        q = rates_with_se(by_p[p])
        for j, k in enumerate(RATES):
            x = i - 0.4 + width * (j + 0.5)
            se = q[k][1] if not math.isnan(q[k][1]) else 0.0
            ax.bar(x, q[k][0], width, yerr=se, color=colours[k], label=k if i == 0 else None, capsize=2,
                   error_kw={"elinewidth": 0.8})
            paper = PAPER_TABLE_I.get(p)
            if paper and k in ("success", "static", "crash"):
                ax.plot([x - width / 2, x + width / 2], [paper[1 + 2 * ("success", "static", "crash").index(k)]] * 2,
                        color="black", lw=2, label="paper (CARLA)" if paper_label else None)
                paper_label = False
    ax.set_xticks(range(len(order)))
    ax.set_xticklabels(order, rotation=20)
    ax.set_ylabel("% of episodes")
    ax.set_ylim(0, 100)
    ax.set_title(title or f"{len(rows)} episodes, ± SE across seeds")
    ax.legend(ncol=6, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.18), frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def summarize(paths: list[Path], out_dir: Path, title: str = "Benchmark summary",
              seeds: set[int] | None = None, scenarios: set[str] | None = None) -> tuple[Path, Path | None, list[str]]:
    """Write out_dir/summary.md and summary.png from the results.csv files under paths
    (only the rows of `seeds` and of `scenarios`, by name, if given)."""
    rows, notes = load_rows(paths)
    if seeds is not None:
        rows = [r for r in rows if r["seed"] in seeds]
    if scenarios is not None:
        rows = [r for r in rows if r["scenario"] in scenarios]
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "summary.md"
    md.write_text(summary_markdown(rows, title))
    png = bar_chart(rows, out_dir / "summary.png") if rows else None
    return md, png, notes
