"""A markdown table of the expert rates `benchmarks/expert_rates.sh` wrote: one row per task
(by name), cells `wins/episodes`, the failed seeds after each cell below its episodes, and the
totals per perturbation.

    .venv/bin/python benchmarks/expert_rates_table.py runs/experts-<commit>/libero-goal
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def table(folder: Path) -> str:
    rows, kinds, n = [], None, None
    for f in sorted(folder.glob("*.json")):
        d = json.loads(f.read_text())
        (suite, cells), = d["success"].items()
        for task, by_ood in cells.items():
            kinds = kinds or list(by_ood)
            n = d["episodes"]
            rows.append((task, by_ood, d["failed"][suite][task]))
    if not rows:
        raise SystemExit(f"no expert-rate records in {folder}")
    out = [f"| task | {' | '.join(kinds)} |", "|---|" + "---|" * len(kinds)]
    for task, by_ood, failed in rows:
        cells = []
        for k in kinds:
            cell = f"{by_ood[k]}/{n}"
            if by_ood[k] < n:
                word = "seed" if len(failed[k]) == 1 else "seeds"
                cell = f"**{cell}** ({word} {', '.join(map(str, failed[k]))})"
            cells.append(cell)
        out.append(f"| {task} | {' | '.join(cells)} |")
    totals = [f"{sum(r[1][k] for r in rows)}/{n * len(rows)}" for k in kinds]
    out.append(f"| total | {' | '.join(totals)} |")
    return "\n".join(out)


if __name__ == "__main__":
    print(table(Path(sys.argv[1])))
