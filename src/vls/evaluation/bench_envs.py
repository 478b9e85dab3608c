"""`vls bench envs`: simulator speed and expert success per task, in and out of distribution.

Speed: environment steps per second of the expert loop without rendering, and with two 224 x 224
cameras rendered (RGB only, and RGB + depth + segmentation) every step, plus the per-frame render
time. Success: the scripted expert over `episodes` seeds per task and perturbation (from
`seed`, over the perturbations `oods`, default all of the suite's), with the seeds that failed
per cell, so that a rate says where it falls short.
"""

from __future__ import annotations

import time
from typing import Any

from tqdm import tqdm

from vls.envs.suites import get_suite


def _rollout(env: Any, seed: int, cams: Any = None, full: bool = False) -> tuple[bool, int]:
    obs, _ = env.reset(seed=seed)
    policy = env.expert(seed=seed)
    for t in range(env.max_steps):
        if cams is not None:
            cams.render(env.data, depth=full, segmentation=full)
        obs, _, success, truncated, _ = env.step(policy.get_action(obs))
        if success or truncated:
            return success, t + 1
    return False, env.max_steps


def speed(suite_name: str, task: str, episodes: int = 3) -> dict[str, float]:
    suite = get_suite(suite_name)
    env = suite.make_env(task, "none")
    out = {}
    cams = env.cameras()
    for key, c, full in (("steps_per_s", None, False), ("steps_per_s_rgb", cams, False),
                         ("steps_per_s_rgbd_seg", cams, True)):
        steps, t0 = 0, time.perf_counter()
        for s in range(episodes):
            steps += _rollout(env, s, c, full)[1]
        out[key] = steps / (time.perf_counter() - t0)
    n_cam = len(cams.names)
    t0 = time.perf_counter()
    for _ in range(20):
        cams.render(env.data, depth=False, segmentation=False)
    out["rgb_ms_per_frame"] = 1e3 * (time.perf_counter() - t0) / (20 * n_cam)
    t0 = time.perf_counter()
    for _ in range(10):
        cams.render(env.data)
    out["rgbd_seg_ms_per_frame"] = 1e3 * (time.perf_counter() - t0) / (10 * n_cam)
    cams.close()
    env.close()
    return out


def _kinds(suite_name: str, oods: list[str] | None) -> list[str]:
    """The perturbations asked for (None: all of the suite's), each checked."""
    known = list(get_suite(suite_name).ood_kinds)
    unknown = [k for k in oods or () if k not in known]
    if unknown:
        raise ValueError(f"unknown perturbation(s) {', '.join(unknown)} for {suite_name}; "
                         f"known: {', '.join(known)}")
    return known if oods is None else list(oods)


def success(suite_name: str, episodes: int, progress: bool = False,
            tasks: list[str] | None = None, oods: list[str] | None = None, seed: int = 0,
            failed: dict[str, dict[str, list[int]]] | None = None) -> dict[str, dict]:
    """`{task: {ood: wins}}` over seeds `seed .. seed + episodes - 1`; `failed`, if given,
    receives `{task: {ood: [seeds that failed]}}`."""
    suite = get_suite(suite_name)
    names = sorted(suite.tasks) if tasks is None else tasks
    kinds = _kinds(suite_name, oods)
    table: dict[str, dict] = {}
    bar = tqdm(total=len(names) * len(kinds) * episodes, disable=not progress,
               desc=f"experts {suite_name}", unit="episode")
    for task in names:
        table[task] = {}
        for ood in kinds:
            env = suite.make_env(task, ood)
            lost: list[int] = []
            try:
                for s in range(seed, seed + episodes):
                    if not _rollout(env, s)[0]:
                        lost.append(s)
                    bar.update(1)
            finally:  # a LIBERO env holds its simulator and renderer: ~200 MB each, 50 a suite
                env.close()
            table[task][ood] = episodes - len(lost)
            if failed is not None:
                failed.setdefault(task, {})[ood] = lost
    bar.close()
    return table


SPEED_TASK = {"tabletop": "lift-red", "metaworld": "pick-place",
              "libero-spatial": "pick-up-the-black-bowl-between-the-plate-and-the-ramekin-and-"
                                "place-it-on-the-plate",
              "libero-object": "pick-up-the-alphabet-soup-and-place-it-in-the-basket",
              "libero-goal": "put-the-bowl-on-the-plate",
              "libero-10": "living-room-scene2-put-both-the-alphabet-soup-and-the-tomato-sauce-"
                           "in-the-basket"}


def run(episodes: int = 20, progress: bool = False, suites: tuple[str, ...] = ("tabletop",
        "metaworld"), tasks: list[str] | None = None, oods: list[str] | None = None,
        seed: int = 0, measure_speed: bool = True) -> dict[str, Any]:
    """`{"speed": {suite: {...}}, "success": {suite: {task: {ood: wins}}}, "failed": {suite:
    {task: {ood: [seeds]}}}, ...}`; `measure_speed` False leaves "speed" empty."""
    from vls.evaluation.bench_steering import machine

    for s in suites:
        _kinds(s, oods)  # a bad --ood fails before the timings
    failed: dict[str, dict] = {s: {} for s in suites}
    return {"speed": {s: speed(s, tasks[0] if tasks else SPEED_TASK[s]) for s in suites}
            if measure_speed else {},
            "success": {s: success(s, episodes, progress, tasks, oods, seed, failed[s])
                        for s in suites},
            "failed": failed, "episodes": episodes, "seed": seed, "machine": machine()}
