"""Expert demonstrations on disk: HDF5 in robomimic's layout, one file per task.

Why this format: one self-describing file per task with chunked, compressed arrays, readable by
robomimic and by the usual converters to LeRobotDataset, with only h5py as a dependency (a
LeRobotDataset writer would pull LeRobot and its video stack onto every machine).

Layout of `<out>/<task>.hdf5`:
  data                       attrs: total (steps), suite, task, ood, format_version, env_args (JSON)
  data/demo_<i>              attrs: num_samples, seed, instruction, success, layout (JSON)
  data/demo_<i>/actions      [N, A] float32, env units: A = 4 (tabletop, Meta-World: delta xyz
                             in [-1, 1], gripper) or 7 (LIBERO: delta xyz, delta axis-angle,
                             gripper)
  data/demo_<i>/rewards      [N] float32       dones [N] uint8 (1 on the success step)
  data/demo_<i>/obs/state    [N, S] float64    the env's state vector before each action
                             (Meta-World: 39; tabletop: 41, fields in `tabletop.env.STATE_FIELDS`;
                             LIBERO: per task, fields in `LiberoEnv.state_fields()`)
  data/demo_<i>/obs/ee_pos   [N, 3] float64    tool-centre position, metres
  data/demo_<i>/obs/<cam>_rgb [N, H, W, 3] uint8, <cam>_depth [N, H, W] float32 (with --render)
A file is written as `<task>.hdf5.partial` and renamed when complete, so an interrupted run never
leaves a file that looks finished; `collect` run again with the same settings keeps the finished
files and records only the tasks that are missing (a changed setting records them anew).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_VERSION = 1


class DemoFileError(ValueError):
    """A demonstration file that is missing, partial, corrupt or not in this layout."""


@dataclass
class Episode:
    seed: int
    instruction: str
    success: bool
    layout: list[float]
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    obs: dict[str, np.ndarray]


def run_expert_episode(env: Any, seed: int, noise: float = 0.0, render: Any = None,
                       rng: np.random.Generator | None = None, hold: int = 0) -> Episode:
    """Roll out the env's expert once; Gaussian action noise (std `noise`) varies the demos.

    The episode ends on success (or `hold` steps after it, so that a policy also learns to stay
    at the goal rather than drift once there) or at the env's step limit (`env.max_steps`).
    `success` is whether the task was achieved; `dones` is 1 from the first success step on."""
    obs, info = env.reset(seed=seed)
    policy = env.expert(seed=seed)  # after reset: experts read the episode's layout
    rng = rng or np.random.default_rng(seed)
    acts, rews, dones, states, ee = [], [], [], [], []
    images: dict[str, list[np.ndarray]] = {}
    success, achieved, left = False, False, hold
    for _ in range(env.max_steps):
        a = np.asarray(policy.get_action(obs))
        a = np.clip(a + noise * rng.standard_normal(a.shape), -1, 1)
        states.append(obs.copy())
        ee.append(env.hand_pos)
        if render is not None:
            for name, view in render.render(env.data, segmentation=False).items():
                images.setdefault(f"{name}_rgb", []).append(view.rgb)
                images.setdefault(f"{name}_depth", []).append(view.depth)
        obs, r, success, truncated, _ = env.step(a)
        achieved = achieved or success
        acts.append(a.astype(np.float32))
        rews.append(r)
        dones.append(achieved)
        if truncated or (achieved and left <= 0):
            break
        left -= int(achieved)
    data = {"state": np.array(states), "ee_pos": np.array(ee)}
    data |= {k: np.stack(v) for k, v in images.items()}
    return Episode(seed, info["instruction"], bool(achieved), info["layout"],
                   np.array(acts, np.float32), np.array(rews, np.float32),
                   np.array(dones, np.uint8), data)


def write_demos(path: Path, episodes: list[Episode], attrs: dict[str, Any]) -> Path:
    import h5py

    path = Path(path)
    partial = path.with_name(path.name + ".partial")
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(partial, "w") as f:
        g = f.create_group("data")
        for k, v in attrs.items():
            g.attrs[k] = v if isinstance(v, int | float | str) else json.dumps(v)
        g.attrs["format_version"] = FORMAT_VERSION
        g.attrs["total"] = int(sum(len(e.actions) for e in episodes))
        for i, e in enumerate(episodes):
            d = g.create_group(f"demo_{i}")
            d.attrs.update({"num_samples": len(e.actions), "seed": e.seed,
                            "instruction": e.instruction, "success": e.success,
                            "layout": json.dumps(e.layout)})
            d.create_dataset("actions", data=e.actions, compression="gzip")
            d.create_dataset("rewards", data=e.rewards)
            d.create_dataset("dones", data=e.dones)
            for k, v in e.obs.items():
                d.create_dataset(f"obs/{k}", data=v, compression="gzip", chunks=True)
    os.replace(partial, path)
    return path


def load_demos(path: str | Path) -> tuple[dict[str, Any], list[Episode]]:
    """`(file attrs, episodes)`; DemoFileError with the reason for anything unreadable."""
    import h5py

    path = Path(path)
    if not path.exists():
        partial = path.with_name(path.name + ".partial")
        hint = " (a .partial file is there: the run that wrote it did not finish)" \
            if partial.exists() else ""
        raise DemoFileError(f"{path}: no such file{hint}")
    try:
        with h5py.File(path, "r") as f:
            if "data" not in f:
                raise DemoFileError(f"{path}: no 'data' group: not a demonstration file")
            g = f["data"]
            if g.attrs.get("format_version") != FORMAT_VERSION:
                raise DemoFileError(f"{path}: format_version {g.attrs.get('format_version')!r}"
                                    f", expected {FORMAT_VERSION}")
            attrs = {k: _attr(v) for k, v in g.attrs.items()}
            episodes = []
            for name in sorted(g, key=lambda n: int(n.split("_")[-1])):
                d = g[name]
                n = int(d.attrs["num_samples"])
                ep = Episode(int(d.attrs["seed"]), str(d.attrs["instruction"]),
                             bool(d.attrs["success"]), json.loads(d.attrs["layout"]),
                             d["actions"][()], d["rewards"][()], d["dones"][()],
                             {k: d["obs"][k][()] for k in d["obs"]})
                if any(len(a) != n for a in (ep.actions, ep.rewards, ep.dones,
                                             *ep.obs.values())):
                    raise DemoFileError(f"{path}: {name} has arrays of unequal length")
                episodes.append(ep)
    except DemoFileError:
        raise
    except (OSError, KeyError, ValueError) as e:
        raise DemoFileError(f"{path}: corrupt or incomplete demonstration file ({e})") from None
    return attrs, episodes


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, str) and v[:1] in "[{":
        try:
            return json.loads(v)
        except json.JSONDecodeError:
            return v
    return v.item() if isinstance(v, np.generic) else v


def _finished(path: Path, attrs: dict[str, Any], episodes: int, seed: int) -> int | None:
    """Successful episodes in a complete file recorded with these settings, else None."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            g = f["data"]
            if any(_attr(g.attrs.get(k)) != v for k, v in attrs.items()):
                return None
            demos = [(int(g[f"demo_{i}"].attrs["seed"]), bool(g[f"demo_{i}"].attrs["success"]))
                     for i in range(len(g))]
    except (OSError, KeyError):
        return None
    if len(demos) != episodes or demos[0][0] != seed:
        return None
    return sum(ok for _, ok in demos)


def collect(make_env: Callable[[str], Any], tasks: list[str], episodes: int, seed: int,
            out: str | Path, suite: str, ood: str, noise: float = 0.0, render: bool = False,
            progress: bool = True, hold: int = 0, workers: int = 1) -> dict[str, Any]:
    """Record `episodes` expert episodes per task (seeds seed, seed + 1, ...) to out/<task>.hdf5.

    `workers` > 1 runs the episodes in that many processes (`make_env` must then be picklable,
    e.g. a class or a functools.partial); each file is written once all of its task's episodes
    are in, and the episodes are the same as with one process. A task whose file is already
    there, complete and made with the same settings, is kept (`"resumed": true` in its row).
    Returns the summary `{"suite", "tasks": {NAME: {"episodes", "success"}}, "out"}`."""
    from tqdm import tqdm

    summary: dict[str, Any] = {"suite": suite, "tasks": {}, "out": str(out)}
    settings = {"suite": suite, "ood": ood, "noise": noise, "hold": hold, "render": int(render)}
    todo = []
    for name in tasks:
        done = _finished(Path(out) / f"{name}.hdf5", {**settings, "task": name}, episodes, seed)
        if done is None:
            todo.append(name)
        else:
            summary["tasks"][name] = {"episodes": episodes, "success": done, "resumed": True}
    tasks = todo
    bar = tqdm(total=len(tasks) * episodes, desc="collect", unit="episode", disable=not progress)
    jobs = [(name, seed + i) for name in tasks for i in range(episodes)]
    args = (make_env, noise, render, hold)
    if workers > 1:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(workers, initializer=_worker_init, initargs=args)
        results = pool.imap(_worker_episode, jobs)
    else:
        pool = None
        _worker_init(*args)
        results = map(_worker_episode, jobs)
    eps: list[Episode] = []
    try:
        for (name, _), ep in zip(jobs, results, strict=True):
            eps.append(ep)
            bar.update(1)
            bar.set_postfix(task=name, success=sum(e.success for e in eps))
            if len(eps) == episodes:
                write_demos(Path(out) / f"{name}.hdf5", eps,
                            {**settings, "task": name,
                             "env_args": {"suite": suite, "task": name, "ood": ood}})
                summary["tasks"][name] = {"episodes": episodes,
                                          "success": sum(e.success for e in eps)}
                eps = []
    finally:
        if pool is not None:
            pool.terminate()
        _worker_close()
        bar.close()
    return summary


_WORKER: dict[str, Any] = {}


def _worker_init(make_env: Callable[[str], Any], noise: float, render: bool, hold: int) -> None:
    _WORKER.update(make_env=make_env, noise=noise, render=render, hold=hold, task=None)


def _worker_close() -> None:
    cams, env = _WORKER.pop("cams", None), _WORKER.pop("env", None)
    if cams is not None:
        cams.close()
    if env is not None:
        env.close()
    _WORKER["task"] = None


def _worker_episode(job: tuple[str, int]) -> Episode:
    """One expert episode of (task, seed); the process keeps one env (that of its last task)."""
    name, s = job
    w = _WORKER
    if w["task"] != name:
        _worker_close()
        w["env"] = w["make_env"](name)
        w["cams"] = w["env"].cameras() if w["render"] else None
        w["task"] = name
    return run_expert_episode(w["env"], s, noise=w["noise"], render=w["cams"], hold=w["hold"])
