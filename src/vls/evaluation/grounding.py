"""`vls ground` and `vls bench grounding`: ground a tabletop, Meta-World or LIBERO scene and
measure it against the simulator's ground truth (`vls.envs.tabletop.grounding`,
`vls.envs.metaworld_grounding`, `vls.envs.libero.grounding`:
object labels, calibrated frames, exact centres and surfaces).

Errors per object (metres): `center_error_m`, the object's centre keypoint to the centre of its
geoms' bounding box; `max_surface_error_m`, the farthest of its surface keypoints from its exact
surface (meshes: point-to-triangle; the centre keypoint lies inside and is not counted).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def scene_module(suite: str) -> Any:
    """The suite's grounding helpers: `object_labels`, `present`, `frames`, `ground_truth`."""
    from vls.grounding.camera import GroundingError

    if suite == "tabletop":
        from vls.envs.tabletop import grounding as tg

        return tg
    if suite.startswith("libero-"):
        from vls.envs.libero import grounding as lg

        return lg
    if suite == "metaworld":
        from vls.envs import metaworld_grounding as mg

        return mg
    raise GroundingError(f"grounding is available for --suite tabletop, metaworld and the "
                         f"LIBERO suites, not {suite!r}")


def make_grounder(env: Any, segmenter: str = "simulator", features: str = "color",
                  boxes: str = "simulator", suite: str = "tabletop") -> Any:
    """`segmenter`: simulator | sam:PATH_OR_ID (prompted with `boxes`: simulator — the boxes of
    the simulator's masks — or owlv2:PATH_OR_ID); `features`: color | dinov2:PATH_OR_ID."""
    from vls.grounding.camera import GroundingError
    from vls.grounding.features import ColorFeatures, Dinov2Features
    from vls.grounding.pipeline import Grounder
    from vls.grounding.segmentation import SamSegmenter, SimulatorBoxes, SimulatorSegmenter

    sim = SimulatorSegmenter(scene_module(suite).object_labels(env))
    if segmenter == "simulator":
        seg = sim
    elif segmenter.startswith("sam:"):
        if boxes == "simulator":
            source = SimulatorBoxes(sim)
        elif boxes.startswith("owlv2:"):
            from vls.grounding.detection import OwlDetector

            source = OwlDetector(boxes[6:])
        else:
            raise GroundingError(f"--boxes {boxes!r}: use simulator or owlv2:PATH_OR_ID")
        seg = SamSegmenter(segmenter[4:], boxes=source)
    else:
        raise GroundingError(f"--segmenter {segmenter!r}: use simulator or sam:PATH_OR_ID")
    if features == "color":
        feats = ColorFeatures()
    elif features.startswith("dinov2:"):
        feats = Dinov2Features(features[7:])
    else:
        raise GroundingError(f"--features {features!r}: use color or dinov2:PATH_OR_ID")
    return Grounder(seg, feats)


def measure(env: Any, grounding: Any, labels: list[str], suite: str = "tabletop"
            ) -> dict[str, Any]:
    ground_truth = scene_module(suite).ground_truth

    objects = {}
    for label in labels:
        kps = [k for k in grounding.keypoints if k.object == label]
        row: dict[str, Any] = {"keypoints": len(kps), "center_error_m": None,
                               "max_surface_error_m": None}
        if kps:
            centre, distance = ground_truth(env, label)
            row["center_error_m"] = float(np.linalg.norm(np.array(kps[0].xyz) - centre))
            surface = [k.xyz for k in kps if k.kind == "surface"]
            row["max_surface_error_m"] = float(distance(np.array(surface)).max()) \
                if surface else 0.0
        objects[label] = row
    errors = [r["center_error_m"] for r in objects.values() if r["center_error_m"] is not None]
    return {"objects": objects, "median_center_error_m": float(np.median(errors))
            if errors else None}


def ground_scene(seed: int, ood: str, task: str | None = None, segmenter: str = "simulator",
                 features: str = "color", out: str | Path | None = None,
                 boxes: str = "simulator", suite: str = "tabletop") -> dict[str, Any]:
    """Ground one scene of `suite` (`task`: default open-drawer on the tabletop, drawer-open on
    Meta-World, the suite's first task on LIBERO) after `reset(seed)`."""
    scene_module(suite)  # a clear error for a suite without grounding
    if suite == "tabletop":
        from vls.envs.tabletop.env import GROUNDING_CAMERAS, TabletopEnv

        env, names = TabletopEnv(task or "open-drawer", ood), GROUNDING_CAMERAS
    elif suite == "metaworld":
        from vls.envs.metaworld import CAMERAS, MetaWorldEnv

        env, names = MetaWorldEnv(task or "drawer-open", ood), CAMERAS
    else:
        from vls.envs.libero.env import CAMERAS, LiberoEnv
        from vls.envs.libero.tasks import suite_tasks

        env, names = LiberoEnv(suite, task or next(iter(suite_tasks(suite))), ood), CAMERAS
    try:
        env.reset(seed=seed)
        cams = env.cameras(names)
        try:
            report, frames, result = ground_env(env, cams, suite, segmenter, features, boxes)
        finally:
            cams.close()
    finally:
        if suite != "tabletop":
            env.close()
    report.update(seed=seed, ood=ood)
    if out is not None:
        _write(Path(out), frames, result, report)
    return report


def ground_env(env: Any, cams: Any, suite: str = "tabletop", segmenter: str = "simulator",
               features: str = "color", boxes: str = "simulator"
               ) -> tuple[dict[str, Any], list, Any]:
    """Ground the env's scene now through `cams`: (report, frames, grounding result)."""
    sm = scene_module(suite)
    grounder = make_grounder(env, segmenter, features, boxes, suite)
    t0 = time.perf_counter()
    frames = sm.frames(env, cams)
    render_ms = 1000 * (time.perf_counter() - t0)
    labels = sm.present(env)
    result = grounder.ground(frames, labels)
    report = measure(env, result, labels, suite)
    report.update(ms_per_frame=result.ms, render_ms=render_ms, views=len(frames),
                  missing=result.missing)
    return report, frames, result


def _write(out: Path, frames: list, result: Any, report: dict) -> None:
    import imageio.v3 as iio

    from vls.grounding.annotate import annotate

    out.mkdir(parents=True, exist_ok=True)
    table = [{"id": k.id, "label": k.label, "xyz": list(k.xyz)} for k in result.keypoints]
    detail = [{"id": k.id, "object": k.object, "kind": k.kind} for k in result.keypoints]
    (out / "keypoints.json").write_text(json.dumps(
        {"keypoints": table, "detail": detail, **report}, indent=1))
    for f in frames:
        iio.imwrite(out / f"annotated_{f.name}.png", annotate(f, result.keypoints))


def bench(seeds: int, oods: list[str], first_seed: int = 0, progress: bool = False
          ) -> dict[str, Any]:
    from tqdm import tqdm

    rows = []
    jobs = [(o, s) for o in oods for s in range(first_seed, first_seed + seeds)]
    for ood, seed in tqdm(jobs, disable=not progress, desc="grounding"):
        rows.append(ground_scene(seed, ood))
    out: dict[str, Any] = {}
    for ood in oods:
        rs = [r for r in rows if r["ood"] == ood]
        objs = [o for r in rs for o in r["objects"].values()]
        found = [o for o in objs if o["keypoints"]]
        out[ood] = {
            "scenes": len(rs), "objects": len(objs), "objects_with_keypoints": len(found),
            "median_center_error_m": float(np.median([o["center_error_m"] for o in found])),
            "p90_center_error_m": float(np.percentile([o["center_error_m"] for o in found], 90)),
            "max_surface_error_m": float(max(o["max_surface_error_m"] for o in found)),
            "keypoints_per_object_max": max(o["keypoints"] for o in found),
            "keypoints_per_object_mean": float(np.mean([o["keypoints"] for o in found])),
            "ms_per_frame_median": float(np.median([r["ms_per_frame"] for r in rs[1:] or rs])),
            "render_ms_median": float(np.median([r["render_ms"] for r in rs])),
            "missing": sorted({m for r in rs for m in r["missing"]})}
    return out


def _ground(args: argparse.Namespace) -> int:
    from vls.grounding.camera import GroundingError

    try:
        scene_module(args.suite)
    except GroundingError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        report = ground_scene(args.seed, args.ood, args.task, args.segmenter, args.features,
                              args.out, args.boxes, args.suite)
    except (GroundingError, KeyError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({k: report[k] for k in ("objects", "median_center_error_m",
                                                  "ms_per_frame")}))
        return 0
    for label, row in report["objects"].items():
        c, s = row["center_error_m"], row["max_surface_error_m"]
        print(f"{label:24s} {row['keypoints']} keypoints" + (
            f"  centre error {100 * c:.2f} cm  surface error {100 * s:.2f} cm" if row[
                "keypoints"] else "  (not found)"))
    print(f"median centre error {100 * report['median_center_error_m']:.2f} cm, "
          f"{report['ms_per_frame']:.0f} ms per frame ({report['views']} views) -> {args.out}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    result = bench(args.seeds, args.ood.split(","), args.seed,
                   progress=not args.json and sys.stderr.isatty())
    print(json.dumps(result, indent=None if args.json else 1))
    return 0


def add_parsers(sub: Any, bench_sub: Any, positive: Any, non_negative: Any) -> None:
    g = sub.add_parser("ground",
                       help="ground a tabletop, Meta-World or LIBERO scene into 3D keypoints")
    g.add_argument("--suite", default="tabletop",
                   help="tabletop | metaworld | libero-spatial | libero-object | libero-goal | "
                        "libero-10")
    g.add_argument("--seed", type=non_negative, default=0)
    g.add_argument("--ood", default="none")
    g.add_argument("--task", default=None, help="the task whose layout is sampled (default: "
                   "open-drawer on the tabletop, the suite's first task on LIBERO)")
    g.add_argument("--segmenter", default="simulator", help="simulator | sam:PATH_OR_ID")
    g.add_argument("--boxes", default="simulator",
                   help="SAM's box prompts: simulator | owlv2:PATH_OR_ID")
    g.add_argument("--features", default="color", help="color | dinov2:PATH_OR_ID")
    g.add_argument("--out", required=True, help="folder: keypoints.json, annotated_<view>.png")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=_ground)
    b = bench_sub.add_parser("grounding", help="grounding error and time over many scenes")
    b.add_argument("--seeds", type=positive, default=20)
    b.add_argument("--seed", type=non_negative, default=0, help="first seed")
    b.add_argument("--ood", default="none,position,distractor")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_bench)


KEYPOINT_SOURCES = ("state", "grounding")


def keypoint_source(env: Any, suite: str, kind: str = "state",
                    kinds: tuple[str, ...] = ("centre",)) -> tuple[Any, Any]:
    """The controller's keypoints for an episode: `state` (the simulator's scene points) or
    `grounding` (RGB-D views of the grounding cameras, simulator masks, colour features,
    tracked every chunk; `kinds`: which grounded keypoints the table lists). Returns
    `(source, cameras or None)`; close the cameras after."""
    from vls.control.keypoints import GroundedKeypoints, StateKeypoints

    if kind == "state":
        return StateKeypoints(env), None
    if kind != "grounding":
        raise ValueError(f"--keypoints {kind!r}: use one of {KEYPOINT_SOURCES}")
    if suite == "tabletop":
        from vls.envs.tabletop.env import GROUNDING_CAMERAS as cameras
    elif suite.startswith("libero-"):
        from vls.envs.libero.env import CAMERAS as cameras  # agentview and the wrist
    elif suite == "metaworld":
        from vls.envs.metaworld import CAMERAS as cameras  # corner2 and topview
    else:
        raise ValueError(f"--keypoints grounding is not available on {suite!r} (no object "
                         "labels and calibrated cameras); use --keypoints state")
    sm = scene_module(suite)
    cams = env.cameras(cameras)
    anchors = sm.anchors(env) if hasattr(sm, "anchors") else None
    return GroundedKeypoints(make_grounder(env, suite=suite), lambda: sm.frames(env, cams),
                             sm.present(env), kinds, anchors), cams


def drawn_image(env: Any, cams: Any, camera: str, source: Any) -> np.ndarray:
    """The VLM's image: `camera`'s view now with the source's keypoints numbered on it (ids as
    in the keypoint table), `[2H, 2W, 3]` uint8."""
    from vls.control.keypoints import GroundedKeypoints
    from vls.grounding.annotate import annotate
    from vls.grounding.camera import RGBDFrame
    from vls.grounding.keypoints import GroundedKeypoint

    view = cams.render(env.data, depth=True, segmentation=False)[camera]
    frame = RGBDFrame(view.rgb, view.depth, view.intrinsics, view.cam_to_world, name=camera)
    if isinstance(source, GroundedKeypoints) and source.keypoints:
        marks = source.keypoints
    else:
        marks = [GroundedKeypoint(k.id, k.label, k.label, "centre", tuple(map(float, xyz)))
                 for k, xyz in zip(source.table(), source.positions().tolist(), strict=True)]
    return annotate(frame, marks)
