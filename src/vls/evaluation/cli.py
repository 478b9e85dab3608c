"""`vls eval`, `vls report` and `vls demo`: argument parsing and printing around the harness."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

DEFAULT_POLICY = {"metaworld": "metaworld-{task}-diffusion", "tabletop": "tabletop-play-diffusion",
                  # one multi-task, instruction-conditioned policy per LIBERO suite (issue 19)
                  **{s: f"{s}-diffusion" for s in ("libero-spatial", "libero-object",
                                                   "libero-goal", "libero-10")}}
# Seeds: 1000-1999 are the dev range (tuning, traces; `vls eval`'s default start), 2000 and up
# the test range (tables, the demo). Demonstrations use 0, 1, ...
DEV_SEED, TEST_SEED = 1000, 2000
# The demo's tasks are a showcase of four task kinds, chosen from the full tabletop `position`
# table (BENCHMARKS.md): two articulated parts (vls near 100 %, but no-prior does as well), a push
# (vls well ahead of no-prior) and a lift (the hardest kind: vls 20 / 30, no-prior 11 / 30). Not
# a sample of the benchmark, and the demo says so.
DEMO_TASKS = "open-drawer,lever-down,push-pink-right,lift-red"
DEMO_METHODS = ("base", "no-prior", "vls")  # no-prior: the validity control (DESIGN.md)
# the full table the demo's figures are to be read against (BENCHMARKS.md, tabletop `position`
# under the evaluation protocol: all 16 tasks, test seeds 2000-2009, commit 5c8cefa, grounded
# keypoints)
FULL_TABLE = ("full tabletop `position` table (16 tasks x 10 test seeds, commit 5c8cefa, "
              "grounded keypoints): vls 87 %, no-prior 61 %, itps 27 %, dynaguide 1 %, base 0 %")
VLM_HELP = ("who writes the reward programs and decides stages: offline (the compiler) | "
            "openai:MODEL | anthropic:MODEL | openai-compatible:BASE_URL,MODEL | replay:DIR "
            "(DIR: an earlier run's OUT/vlm-cache); requests are cached in OUT/vlm-cache")


def default_keypoints(suite: str) -> str:
    """The protocol's keypoints: grounded from the suite's calibrated RGB-D views (every suite
    has them: tabletop, Meta-World, LIBERO); `--keypoints state` (the simulator's scene points)
    is for diagnosis, labelled `oracle` in records and reports."""
    return "grounding"


def _specs(args: argparse.Namespace, methods: list[str]):
    from vls.envs.suites import get_suite
    from vls.evaluation.harness import plan

    suite = get_suite(args.suite)
    tasks = sorted(suite.tasks) if args.tasks == "all" else args.tasks.split(",")
    unknown = [t for t in tasks if t not in suite.tasks]
    if unknown:
        raise ValueError(f"unknown {args.suite} task(s) {unknown}; known: {sorted(suite.tasks)}")
    if args.ood not in suite.ood_kinds:
        raise ValueError(f"--ood {args.ood!r} is not available for {args.suite}; known: "
                         f"{list(suite.ood_kinds)}")
    keypoints = getattr(args, "keypoints", None) or default_keypoints(args.suite)
    policy = args.policy or DEFAULT_POLICY[args.suite]
    specs = []
    for t in tasks:
        specs += plan(args.suite, [t], args.ood, methods, args.episodes, args.seed,
                      policy.format(task=t), args.instruction, args.max_steps, args.vlm,
                      keypoints)
    return specs


def _check_vlm(spec: str) -> None:
    """Fail before any episode on a bad `--vlm` spec, a missing key or an empty replay folder."""
    from vls.vlm import make_backend

    make_backend(spec)


def _table(summary: dict) -> str:
    methods = summary["methods"]
    groups = sorted({g for m in methods.values() for g in m["by_group"]})
    lines = [f"{'method':18s} " + " ".join(f"{g:>12s}" for g in [*groups, "all"])
             + f" {'chunk ms':>9s}"]
    for name, m in methods.items():
        cells = [m["by_group"].get(g) for g in groups] + [m["success"]]
        ms = m["chunk_ms_median"]
        lines.append(f"{name:18s} " + " ".join(f"{100 * c:11.0f}%" if c is not None
                                               else f"{'-':>12s}" for c in cells)
                     + (f" {ms:9.1f}" if ms is not None else f" {'-':>9s}")
                     + f"   ({m['episodes']} episodes)")
    return "\n".join(lines)


def _eval(args: argparse.Namespace) -> int:
    from vls.evaluation.harness import evaluate, summarize
    from vls.evaluation.methods import MethodError, parse_methods

    try:
        methods = parse_methods(args.methods, args.particles)
        _check_vlm(args.vlm)
        specs = _specs(args, methods)
        records = evaluate(specs, args.out, workers=args.workers, backend=args.backend,
                           progress=not args.json and sys.stderr.isatty())
    except (MethodError, ValueError, RuntimeError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.video:
        _videos(args, methods)
    summary = summarize(records, args.suite, args.ood)
    if args.json:
        print(json.dumps(summary))
    else:
        print(_table(summary))
        print(f"episodes: {Path(args.out) / 'episodes.jsonl'}")
    return 0


def _videos(args: argparse.Namespace, methods: list[str]) -> list[Path]:
    """One video per method and task: the first seed's episode, rerun with frames."""
    from vls.evaluation.episode import run_episode
    from vls.evaluation.harness import with_vlm_cache
    from vls.evaluation.video import write_video

    out = []
    seen = set()
    for spec in _specs(args, methods):
        if (spec.method, spec.task) in seen:
            continue
        seen.add((spec.method, spec.task))
        frames: list = []
        rec = run_episode(with_vlm_cache(spec, args.out), frames=frames, camera="front")
        tag = "success" if rec["success"] else "fail"
        out.append(write_video(frames, Path(args.out) / "videos" /
                               f"{spec.method}_{spec.task}_{spec.ood}_s{spec.seed}_{tag}.mp4"))
    return out


def _report(args: argparse.Namespace) -> int:
    from vls.evaluation.report import write_report

    try:
        path = write_report(args.dir, figures=not args.no_figures)
    except (FileNotFoundError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"report: {path}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from vls.evaluation.harness import evaluate, summarize
    from vls.evaluation.report import write_report

    out = Path(args.out or f"runs/demo-{time.strftime('%Y%m%d-%H%M%S')}")
    args.suite, args.instruction, args.policy, args.out = "tabletop", None, None, str(out)
    try:
        _check_vlm(args.vlm)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    specs = _specs(args, list(DEMO_METHODS))
    reasoner = "offline reward compiler" if args.vlm == "offline" else f"VLM {args.vlm}"
    print(f"vls demo: tabletop, bundled play policy, {reasoner}; "
          f"{len(specs)} episodes under `{args.ood}` -> {out}", file=sys.stderr)
    records = evaluate(specs, out, workers=args.workers, progress=sys.stderr.isatty())
    summary = summarize(records, "tabletop", args.ood)
    print(_table(summary))
    for t in sorted({r["task"] for r in records}):
        row = {m: sum(r["success"] for r in records if r["method"] == m and r["task"] == t)
               for m in DEMO_METHODS}
        print(f"  {t:22s} " + "   ".join(f"{m} {row[m]}/{args.episodes}" for m in DEMO_METHODS))
    print("A steering gain counts only where vls beats both base and no-prior (the same rewards "
          "on an unlearned prior).")
    if args.tasks == DEMO_TASKS:
        print("These tasks are a showcase of four task kinds, chosen from the full table: two "
              "parts (where no-prior does as well as vls), a push (vls ahead) and a lift (the "
              "hardest kind for every method).")
    print(f"Seeds {args.seed}..{args.seed + args.episodes - 1} "
          f"({'test' if args.seed >= TEST_SEED else 'dev, tuning'} range). Read the figures "
          f"against the {FULL_TABLE}.")
    report = write_report(out)
    args.tasks = args.tasks.split(",")[0]
    videos = _videos(args, ["base", "vls"])
    print(f"report and plots: {report}")
    for v in videos:
        print(f"video: {v}")
    return 0


def add_parsers(sub: argparse._SubParsersAction, positive, non_negative) -> None:
    from vls.envs.suites import SUITES

    ev = sub.add_parser("eval", help="evaluate methods on a suite (JSONL per episode, resumable)")
    ev.add_argument("--suite", choices=SUITES, required=True)
    ev.add_argument("--tasks", default="all", help="comma-separated names, or all")
    ev.add_argument("--ood", default="none",
                    help="none | position | distractor | appearance | instruction (tabletop); "
                         "none | position (metaworld); none | position | object | language | "
                         "task (libero-*)")
    ev.add_argument("--methods", default="base,vls",
                    help="comma-separated: base, no-prior, itps, vls, vls-no-grad, vls-no-fk, "
                         "vls-no-rbf, vls-no-adaptive, vls-no-schmitt, vls-sample, vls-pN")
    ev.add_argument("--particles", default=None,
                    help="particle sweep, e.g. 1,2,5,10,20 (adds vls-pN methods)")
    ev.add_argument("--episodes", type=positive, default=20, help="per task and method")
    ev.add_argument("--seed", type=non_negative, default=1000, help="first episode's seed")
    ev.add_argument("--policy", default=None,
                    help="checkpoint folder or bundled name; {task} is replaced by the task "
                         "(default: tabletop-play-diffusion / metaworld-{task}-diffusion / "
                         "<libero suite>-diffusion)")
    ev.add_argument("--instruction", default=None,
                    help="a free-form instruction, judged by each named task's success check")
    ev.add_argument("--max-steps", type=positive, default=None,
                    help="cut episodes at this many steps (default: the suite's limit)")
    ev.add_argument("--workers", type=positive, default=1, help="parallel episode processes")
    ev.add_argument("--backend", choices=("process", "ray"), default="process")
    ev.add_argument("--out", required=True, help="run folder: episodes.jsonl (resumed), videos/")
    ev.add_argument("--vlm", default="offline", help=VLM_HELP)
    ev.add_argument("--keypoints", choices=("state", "grounding"), default=None,
                    help="the steered methods' keypoints: grounded from the RGB-D cameras at the "
                         "start and tracked per chunk (the default), or the simulator's scene "
                         "points (`state`, for diagnosis: labelled oracle)")
    ev.add_argument("--video", action="store_true",
                    help="also write one video per method and task, stage and reward drawn on it")
    ev.add_argument("--json", action="store_true", help="print the summary as JSON")
    ev.set_defaults(func=_eval)

    rep = sub.add_parser("report", help="markdown report and figures of an eval run folder")
    rep.add_argument("dir")
    rep.add_argument("--no-figures", action="store_true")
    rep.set_defaults(func=_report)

    demo = sub.add_parser("demo", help="the main job: base, no-prior and VLS on a few OOD "
                                       "tabletop episodes")
    demo.add_argument("--tasks", default=DEMO_TASKS)
    demo.add_argument("--episodes", type=positive, default=2, help="per task and method")
    demo.add_argument("--ood", default="position")
    demo.add_argument("--seed", type=non_negative, default=TEST_SEED,
                      help=f"first seed (default {TEST_SEED}: the test range; "
                           f"{DEV_SEED}-{TEST_SEED - 1} is for tuning)")
    demo.add_argument("--workers", type=positive, default=2)
    demo.add_argument("--max-steps", type=positive, default=None, help=argparse.SUPPRESS)
    demo.add_argument("--out", default=None, help="default runs/demo-<time>")
    demo.add_argument("--vlm", default="offline", help=VLM_HELP)
    demo.set_defaults(func=_demo)
