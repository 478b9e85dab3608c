"""How much of what users say the offline compiler understands (issue 20).

For every task of a suite it compiles the task's first training template against the scene's
keypoints (simulator state, seed 0, `--ood none`) and then each phrasing of a set: a phrasing is
covered when it compiles to the same program (stage names, gripper commands and reward source)
as the template. Sets: `train` (the suites' templates), `held-out` (the tabletop `instruction`
perturbation's phrasings) and `paraphrases` (benchmarks/data/paraphrases.json, written apart from
the compiler's templates and never tuned on).

    .venv/bin/python benchmarks/compiler_coverage.py [--json] [--show-misses]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from vls.control.keypoints import StateKeypoints
from vls.envs.suites import get_suite
from vls.rewards.compiler import compile_instruction
from vls.rewards.sandbox import RewardProgramError

DATA = Path(__file__).parent / "data" / "paraphrases.json"


def signature(instruction: str, keypoints) -> tuple | str:
    """The program's stages as (name, gripper, source), or the compiler's error."""
    try:
        program = compile_instruction(instruction, keypoints)
    except RewardProgramError as e:
        return f"error: {str(e).splitlines()[0][:120]}"
    return tuple((s.name, s.gripper, s.source) for s in program.stages)


def expand(templates: dict[str, list[str]], task: str) -> list[str]:
    """The paraphrases of one task; keys may hold {c} (cube colour) and {side}."""
    for key, phrases in templates.items():
        c = side = None
        parts = task.split("-")
        if key == "lift-{c}" and parts[0] == "lift":
            c = parts[1]
        elif key == "push-{c}-{side}" and parts[0] == "push" and len(parts) == 3:
            c, side = parts[1], parts[2]
        elif key != task:
            continue
        return [p.format(c=c, side=side) for p in phrases]
    return []


def coverage(suite_name: str, paraphrases: dict[str, list[str]]) -> dict:
    suite = get_suite(suite_name)
    rows = {}
    for name, task in suite.tasks.items():
        env = suite.make_env(name, "none")
        try:
            env.reset(seed=0)
            kps = StateKeypoints(env).table()
        finally:
            env.close()
        want = signature(task.instructions[0], kps)
        sets = {"train": list(task.instructions[1:]),
                "held-out": list(getattr(task, "held_out", ())),
                "paraphrases": expand(paraphrases, name)}
        rows[name] = {k: [{"text": t, "covered": signature(t, kps) == want,
                           "got": None if signature(t, kps) == want else str(signature(t, kps))}
                          for t in v] for k, v in sets.items()}
    totals = {k: [sum(p["covered"] for r in rows.values() for p in r[k]),
                  sum(len(r[k]) for r in rows.values())] for k in ("train", "held-out",
                                                                  "paraphrases")}
    return {"suite": suite_name, "totals": totals, "tasks": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--show-misses", action="store_true")
    args = ap.parse_args()
    data = json.loads(DATA.read_text())
    out = [coverage(s, data[s]) for s in ("tabletop", "metaworld")]
    if args.json:
        print(json.dumps(out, indent=1))
        return
    for res in out:
        print(res["suite"], {k: f"{a}/{b}" for k, (a, b) in res["totals"].items()})
        for task, row in res["tasks"].items():
            cells = {k: f"{sum(p['covered'] for p in v)}/{len(v)}" for k, v in row.items() if v}
            print(f"  {task}: {cells}")
            if args.show_misses:
                for k, v in row.items():
                    for p in v:
                        if not p["covered"]:
                            print(f"    [{k}] {p['text']!r}: {p['got'][:110]}")


if __name__ == "__main__":
    main()
