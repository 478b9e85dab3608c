"""`vls report DIR`: a markdown report and figures from `DIR/episodes.jsonl`.

Per perturbation: success per method and group with a 95 % Wilson interval, mean episode
length and median per-chunk latency; success per task; paired exact McNemar tests of every method
against `vls`, `base` and `no-prior` (episodes paired by task and seed); figures of success per
task per method (as the paper's figure 3), of the ablations, and of success and latency against
particle count. The report names the commit(s) the episodes ran on and flags a table that mixes
commits or ran on a tree with uncommitted changes.
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from pathlib import Path

from vls.evaluation.harness import _median, read_records, wilson
from vls.evaluation.methods import ABLATIONS

ORDER = ("base", "no-prior", "itps", "itps-b10", "itps-target", "dynaguide", "vls", *ABLATIONS)
REFERENCES = ("vls", "base", "no-prior")


def mcnemar(b: int, c: int) -> float:
    """Two-sided exact McNemar p for b and c discordant pairs (binomial, p = 1/2)."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1)) / 2 ** n
    return min(1.0, 2 * tail)


def paired(recs: list[dict], method: str, reference: str) -> tuple[int, int, int, float]:
    """(pairs, b = method only, c = reference only, p) over episodes sharing task and seed."""
    def outcomes(m: str) -> dict[tuple, bool]:
        return {(r["task"], r["seed"]): bool(r["success"]) for r in recs if r["method"] == m}

    mine, ref = outcomes(method), outcomes(reference)
    keys = mine.keys() & ref.keys()
    b = sum(mine[k] and not ref[k] for k in keys)
    c = sum(ref[k] and not mine[k] for k in keys)
    return len(keys), b, c, mcnemar(b, c)


def provenance(records: list[dict]) -> list[str]:
    """Lines naming the commits the episodes ran on, with a warning where the code is mixed."""
    commits = sorted({str(r.get("commit", "unrecorded")) for r in records})
    dirty = sum(1 for r in records if r.get("dirty"))
    lines = [f"Code: commit{'s' if len(commits) > 1 else ''} "
             + ", ".join(f"`{c[:12]}`" for c in commits) + "."]
    if len(commits) > 1:
        lines.append(f"**Warning: these episodes ran on {len(commits)} different commits "
                     "(or some are unrecorded); a table should come from one.**")
    if dirty:
        lines.append(f"**Warning: {dirty} episode(s) ran on a tree with uncommitted changes.**")
    sources: dict[str, set[str]] = defaultdict(set)
    for r in records:
        if "keypoint_source" in r:
            sources[r["keypoint_source"]].add(r["method"])
    names = {"oracle": "oracle (exact simulator state)", "grounding": "grounded from RGB-D"}
    if sources:
        lines.append("Keypoints: " + "; ".join(
            f"{names.get(s, s)} for {', '.join(sorted(ms))}" for s, ms in sorted(sources.items()))
                     + ".")
    return lines


def label_sources(records: list[dict]) -> list[dict]:
    """The records with a method that ran from both grounded and oracle keypoints told apart:
    its oracle episodes become "<method> (oracle)" rows beside the grounded ones, paired with
    them like any other method (a folder that joins a table with its oracle rows)."""
    sources: dict[str, set[str]] = defaultdict(set)
    for r in records:
        sources[r["method"]].add(r.get("keypoint_source", "unrecorded"))
    return [dict(r, method=f"{r['method']} (oracle)")
            if len(sources[r["method"]]) > 1 and r.get("keypoint_source") == "oracle" else r
            for r in records]


def _order(methods: set[str]) -> list[str]:
    sweep = sorted((m for m in methods if re.fullmatch(r"vls-p\d+", m)),
                   key=lambda m: int(m[5:]))
    known = [m for m in ORDER if m in methods]
    return known + sorted(methods - set(known) - set(sweep)) + sweep


def _cell(recs: list[dict]) -> str:
    k, n = sum(bool(r["success"]) for r in recs), len(recs)
    lo, hi = wilson(k, n)
    return f"{100 * k / n:.0f}% ({k}/{n}, {100 * lo:.0f}-{100 * hi:.0f})" if n else "-"


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise RuntimeError("figures need matplotlib: pip install 'vls[plot]'") from e
    return plt


def write_report(run_dir: str | Path, figures: bool = True) -> Path:
    run_dir = Path(run_dir)
    records = label_sources(read_records(run_dir / "episodes.jsonl"))
    if not records:
        raise FileNotFoundError(f"{run_dir}/episodes.jsonl holds no episodes")
    by_ood: dict[str, list[dict]] = defaultdict(list)
    for r in records:
        by_ood[r["ood"]].append(r)
    suites = ", ".join(sorted({r["suite"] for r in records}))
    policies = ", ".join(sorted({r["policy"] for r in records}))
    lines = [f"# Evaluation report: {run_dir.name}", "",
             f"{len(records)} episodes; suite(s) {suites}; policy {policies}. Cells: success rate "
             "(successes / episodes, 95 % Wilson interval in %).", "", *provenance(records), ""]
    for ood, recs in sorted(by_ood.items()):
        methods = _order({r["method"] for r in recs})
        groups = sorted({r["group"] for r in recs})
        tasks = sorted({r["task"] for r in recs})
        cell = defaultdict(list)
        for r in recs:
            cell[(r["method"], r["group"])].append(r)
            cell[(r["method"], r["task"])].append(r)
            cell[(r["method"], "all")].append(r)
        lines += [f"## Perturbation `{ood}`", "",
                  "| method | " + " | ".join([*groups, "all"])
                  + " | mean steps | chunk ms (median) |",
                  "|---" * (len(groups) + 4) + "|"]
        for m in methods:
            allr = cell[(m, "all")]
            ms = _median([x for r in allr for x in r["chunk_ms"]])
            steps = sum(r["steps"] for r in allr) / len(allr)
            lat = f"{ms:.1f}" if ms is not None else "-"
            lines.append(f"| {m} | " + " | ".join(_cell(cell[(m, g)]) for g in [*groups, "all"])
                         + f" | {steps:.0f} | {lat} |")
        lines += ["", "| task | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
        for t in tasks:
            lines.append(f"| {t} | " + " | ".join(
                f"{sum(r['success'] for r in cell[(m, t)])}/{len(cell[(m, t)])}"
                if cell[(m, t)] else "-" for m in methods) + " |")
        lines += _paired_table(recs, methods)
        if figures:
            lines += [""] + [f"![{p.stem}]({p.name})" for p in _figures(run_dir, ood, methods,
                                                                         tasks, cell)]
        lines.append("")
    out = run_dir / "report.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def _paired_table(recs: list[dict], methods: list[str]) -> list[str]:
    refs = [m for m in REFERENCES if m in methods]
    if not refs or len(methods) < 2:
        return []
    lines = ["", "Paired exact McNemar tests (episodes paired by task and seed): b = the method "
             "succeeds where the reference fails, c = the reverse.", "",
             "| method | " + " | ".join(f"vs {r}: b / c (pairs), p" for r in refs) + " |",
             "|---" * (len(refs) + 1) + "|"]
    for m in methods:
        cells = []
        for r in refs:
            n, b, c, p = paired(recs, m, r)
            cells.append("-" if m == r or n == 0 else f"{b} / {c} ({n}), {p:.3g}")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines


def _rate(recs: list[dict]) -> float:
    return sum(bool(r["success"]) for r in recs) / len(recs) if recs else 0.0


def _figures(run_dir: Path, ood: str, methods: list[str], tasks: list[str], cell: dict
             ) -> list[Path]:
    plt = _plt()
    paths = []
    main = [m for m in methods if not re.fullmatch(r"vls-p\d+", m) and m not in ABLATIONS]
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(tasks) * max(1, len(main)) / 2), 4))
    w = 0.8 / max(1, len(main))
    for j, m in enumerate(main):
        ax.bar([i + j * w for i in range(len(tasks))], [_rate(cell[(m, t)]) for t in tasks],
               w, label=m)
    ax.set_xticks([i + 0.4 - w / 2 for i in range(len(tasks))], tasks, rotation=45, ha="right")
    ax.set(ylabel="success rate", ylim=(0, 1.05), title=f"success per task ({ood})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(run_dir / f"success_per_task_{ood}.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    abl = [m for m in ("vls", *ABLATIONS) if m in methods]
    if len(abl) > 1:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        rates = [_rate(cell[(m, "all")]) for m in abl]
        errs = [wilson(sum(r["success"] for r in cell[(m, "all")]), len(cell[(m, "all")]))
                for m in abl]
        ax.bar(abl, rates, yerr=[[r - lo for r, (lo, _) in zip(rates, errs, strict=True)],
                                 [hi - r for r, (_, hi) in zip(rates, errs, strict=True)]],
               capsize=4)
        ax.set(ylabel="success rate", ylim=(0, 1.05), title=f"ablations ({ood})")
        ax.tick_params(axis="x", rotation=30)
        fig.tight_layout()
        paths.append(run_dir / f"ablations_{ood}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    sweep = [m for m in methods if re.fullmatch(r"vls-p\d+", m)]
    if len(sweep) > 1:
        n = [int(m[5:]) for m in sweep]
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(n, [_rate(cell[(m, "all")]) for m in sweep], marker="o", color="C0")
        ax.set(xlabel="particles", ylabel="success rate", ylim=(0, 1.05), xscale="log",
               title=f"particle count ({ood})")
        ax2 = ax.twinx()
        ax2.plot(n, [_median([x for r in cell[(m, "all")] for x in r["chunk_ms"]]) or 0
                     for m in sweep], marker="s", color="C1")
        ax2.set_ylabel("chunk ms (median)", color="C1")
        fig.tight_layout()
        paths.append(run_dir / f"particles_{ood}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths
