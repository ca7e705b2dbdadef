"""The ablation table of the README from results/selection/<row>/results.csv (one row each):
    python results/selection/table.py route_keep route_keep_cv ...     (or paths: results/ablations/route ...)
Rates in % of the row's episodes; `same episodes` = every row has the same (scenario, seed)."""
import csv
import sys
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUTCOMES = ("success", "static", "crash", "offroad", "timeout")


def main(rows: list[str]) -> None:
    keys = None
    print("| row | episodes | " + " | ".join(OUTCOMES) + " |")
    print("|---|---:|" + "---:|" * len(OUTCOMES))
    for row in rows:
        path = (Path(row) if "/" in row else HERE / row) / "results.csv"  # a row folder, or one of results/selection
        if not path.is_file():
            print(f"| `{row}` | not run | " + " | ".join("" for _ in OUTCOMES) + " |")
            continue
        eps = list(csv.DictReader(path.open()))
        k = sorted((e["scenario"], e["seed"]) for e in eps)
        keys = keys or k
        c = Counter(e["outcome"] for e in eps)
        n = len(eps)
        same = "" if k == keys else " (other episodes)"
        print(f"| `{Path(row).name}`{same} | {n} | " + " | ".join(f"{100 * c[o] / n:.1f}" for o in OUTCOMES) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
