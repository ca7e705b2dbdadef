"""The ablation table of the README from results/selection/<row>/results.csv (one row each):
    python results/selection/table.py route_keep route_keep_cv ...     (or paths: results/ablations/route ...)
Rates in % of the row's episodes; `same episodes` = every row has the same (scenario, seed);
lost / gained: the first row's successes the row fails, and the row's successes the first fails."""
import csv
import sys
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUTCOMES = ("success", "static", "crash", "offroad", "timeout")


def main(rows: list[str]) -> None:
    first = None  # the first row's outcome per (scenario, seed)
    print("| row | episodes | " + " | ".join(OUTCOMES) + " | lost / gained |")
    print("|---|---:|" + "---:|" * len(OUTCOMES) + "---:|")
    for row in rows:
        path = (Path(row) if "/" in row else HERE / row) / "results.csv"  # a row folder, or one of results/selection
        if not path.is_file():
            print(f"| `{row}` | not run | " + " | ".join("" for _ in OUTCOMES) + " | |")
            continue
        eps = list(csv.DictReader(path.open()))
        outcome = {(e["scenario"], e["seed"]): e["outcome"] for e in eps}
        first = first or outcome
        c = Counter(outcome.values())
        n = len(eps)
        same = outcome.keys() == first.keys()
        if outcome is first or not same:
            paired = ""
        else:
            lost = sum(first[k] == "success" != outcome[k] for k in first)
            gained = sum(outcome[k] == "success" != first[k] for k in first)
            paired = f"{lost} / {gained}"
        print(f"| `{Path(row).name}`{'' if same else ' (other episodes)'} | {n} | "
              + " | ".join(f"{100 * c[o] / n:.1f}" for o in OUTCOMES) + f" | {paired} |")


if __name__ == "__main__":
    main(sys.argv[1:])
