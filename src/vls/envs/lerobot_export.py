"""Demonstrations as a LeRobotDataset (`vls collect --format lerobot`), LeRobot's own format.

The demonstrations are recorded as usual (HDF5, `vls.envs.demos`, resumable) into `OUT/hdf5/`, then
written with LeRobot's own writer (`LeRobotDataset.create` / `add_frame` / `save_episode` /
`finalize`, lerobot 0.7: needs `.venv-lerobot`) with `OUT` as the dataset's root, so that
`lerobot-train --dataset.repo_id=vls/<suite> --dataset.root=OUT` trains on it as it is.

Features (per frame, one frame = one control step at the suite's rate, `FPS`):
  observation.state             float32 [P]  the proprioceptive head of the suite's state vector
                                             (`PROPRIO`: tabletop / Meta-World 4 = tcp xyz and
                                             gripper; LIBERO 16 = eef pos, quat, fingers, joints)
  observation.environment_state float32 [E]  the rest of the state vector (the scene)
  action                        float32 [A]  the env's action (tabletop / Meta-World 4, LIBERO 7)
  observation.images.<cam>      image [H, W, 3] uint8, each camera recorded with --render
  task                                       the episode's instruction
`vls eval --policy lerobot:PATH` splits the suite's state at the same P (from the policy's
`observation.state` shape). Only successful demonstrations are written (`successful_only`).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from vls.envs.demos import DemoFileError, load_demos

FPS = {"tabletop": 80, "metaworld": 80, "libero": 20}  # control steps per second (0.0125 s; 20 Hz)
PROPRIO = {"tabletop": 4, "metaworld": 4, "libero": 16}
PARTS = ("meta", "data", "images", "videos")  # what LeRobot writes under a dataset's root


class ExportError(ValueError):
    """The demonstrations cannot be written as a LeRobotDataset (no lerobot, bad files)."""


def _family(suite: str) -> str:
    return "libero" if suite.startswith("libero-") else suite


def _check() -> str:
    try:  # the package's import runs the check (and raises LeRobotUnavailable, an ImportError)
        from vls.policies.lerobot import __version_lerobot__
    except ImportError as e:
        raise ExportError(f"--format lerobot needs LeRobot: {e} It lives in .venv-lerobot: "
                          "`make lerobot`, then `.venv-lerobot/bin/vls collect ...`") from None
    return __version_lerobot__


def isolated(fn: Any, *args: Any) -> Any:
    """`fn(*args)` in a fresh (spawned) process. LeRobot's imports reach triton through torch's
    compiler, and importing triton in a process where MuJoCo's OSMesa renderer is loaded
    segfaults (seen with `vls collect --render`); a process of its own keeps them apart."""
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, args)


def check_lerobot() -> str:
    """The installed lerobot's version (checked in a process of its own); ExportError if none."""
    return isolated(_check)


def _lerobot_dataset() -> Any:
    _check()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset


def features(suite: str, state_dim: int, action_dim: int, cameras: dict[str, tuple]
             ) -> dict[str, dict]:
    """LeRobot's feature spec for a suite's demonstrations (see the module docstring)."""
    p = PROPRIO[_family(suite)]
    if state_dim <= p:
        raise ExportError(f"a {suite} state of {state_dim} numbers has no scene part after its "
                          f"first {p} (proprioception)")
    spec = {"observation.state": {"dtype": "float32", "shape": (p,), "names": None},
            "observation.environment_state": {"dtype": "float32", "shape": (state_dim - p,),
                                              "names": None},
            "action": {"dtype": "float32", "shape": (action_dim,), "names": None}}
    for cam, shape in cameras.items():
        spec[f"observation.images.{cam}"] = {"dtype": "image", "shape": tuple(shape),
                                             "names": ["height", "width", "channels"]}
    return spec


def export(hdf5_dir: str | Path, out: str | Path, suite: str, tasks: list[str],
           successful_only: bool = True) -> dict[str, Any]:
    """`write` in a process of its own (`isolated`): what `vls collect --format lerobot` calls."""
    return isolated(write, hdf5_dir, out, suite, tasks, successful_only)


def write(hdf5_dir: str | Path, out: str | Path, suite: str, tasks: list[str],
          successful_only: bool = True) -> dict[str, Any]:
    """Write the demonstrations of `tasks` (`hdf5_dir/<task>.hdf5`) as one LeRobotDataset rooted at
    `out` (its earlier meta / data / images are replaced; other files there are kept).
    Returns `{"dataset", "repo_id", "fps", "episodes", "frames", "features"}`."""
    dataset_class = _lerobot_dataset()
    runs = []
    for task in tasks:
        try:
            runs.append(load_demos(Path(hdf5_dir) / f"{task}.hdf5"))
        except DemoFileError as e:
            raise ExportError(str(e)) from None
    episodes = [e for _, eps in runs for e in eps if e.success or not successful_only]
    if not episodes:
        raise ExportError(f"no {'successful ' if successful_only else ''}demonstrations of "
                          f"{tasks} in {hdf5_dir}")
    first = episodes[0]
    cams = {k[:-4]: v.shape[1:] for k, v in first.obs.items() if k.endswith("_rgb")}
    spec = features(suite, first.obs["state"].shape[1], first.actions.shape[1], cams)
    p = spec["observation.state"]["shape"][0]
    out = Path(out)
    building = out / ".lerobot-partial"
    shutil.rmtree(building, ignore_errors=True)
    repo_id = f"vls/{suite}"
    fps = FPS[_family(suite)]
    ds = dataset_class.create(repo_id, fps=fps, features=spec, root=building, use_videos=False)
    frames = 0
    for e in episodes:
        state = e.obs["state"].astype(np.float32)
        for t in range(len(e.actions)):
            frame = {"observation.state": state[t, :p],
                     "observation.environment_state": state[t, p:],
                     "action": e.actions[t].astype(np.float32), "task": e.instruction}
            for cam in cams:
                frame[f"observation.images.{cam}"] = e.obs[f"{cam}_rgb"][t]
            ds.add_frame(frame)
        ds.save_episode()
        frames += len(e.actions)
    ds.finalize()
    for part in PARTS:  # replace the dataset at `out`, keep the rest (hdf5/)
        shutil.rmtree(out / part, ignore_errors=True)
        if (building / part).exists():
            (building / part).rename(out / part)
    shutil.rmtree(building, ignore_errors=True)
    return {"dataset": str(out), "repo_id": repo_id, "fps": fps, "episodes": len(episodes),
            "frames": frames, "features": sorted(spec)}
