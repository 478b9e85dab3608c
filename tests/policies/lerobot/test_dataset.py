"""`vls collect --format lerobot`: the demonstrations as a LeRobotDataset, read back by LeRobot."""

import json

import numpy as np
import pytest

from tests.policies.lerobot.helpers import vlr  # noqa: F401  (skips without lerobot)
from vls.cli import main
from vls.envs.demos import load_demos
from vls.envs.lerobot_export import ExportError, features


def test_collect_writes_a_lerobot_dataset_that_lerobot_reads_back(tmp_path, capsys):
    out = tmp_path / "ds"
    rc = main(["collect", "--suite", "tabletop", "--tasks", "open-drawer,lift-red",
               "--episodes", "2", "--render", "--format", "lerobot", "--out", str(out), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert summary["lerobot"]["episodes"] == 4 and summary["lerobot"]["fps"] == 80
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("vls/tabletop", root=out)
    _, demos = load_demos(out / "hdf5" / "lift-red.hdf5")
    assert ds.num_episodes == 4 and len(ds) == summary["lerobot"]["frames"]
    first = int(ds.meta.episodes["dataset_from_index"][2])  # lift-red's first episode
    frame = ds[first + 5]
    state = demos[0].obs["state"][5].astype(np.float32)
    assert np.allclose(frame["observation.state"].numpy(), state[:4])  # tcp xyz + gripper
    assert np.allclose(frame["observation.environment_state"].numpy(), state[4:])
    assert np.allclose(frame["action"].numpy(), demos[0].actions[5])
    assert frame["task"] == demos[0].instruction
    image = frame["observation.images.front"]  # LeRobot's layout: [3, H, W] floats in [0, 1]
    rgb = demos[0].obs["front_rgb"][5]
    assert image.shape == (3, *rgb.shape[:2])
    assert np.allclose(image.permute(1, 2, 0).numpy() * 255, rgb, atol=1)


def test_collect_again_rewrites_the_dataset_and_keeps_the_recordings(tmp_path, capsys):
    out = tmp_path / "ds"
    args = ["collect", "--suite", "tabletop", "--tasks", "press-button", "--episodes", "1",
            "--format", "lerobot", "--out", str(out), "--json"]
    assert main(args) == 0
    recorded = (out / "hdf5" / "press-button.hdf5").stat().st_mtime_ns
    assert main(args) == 0  # resumed: the HDF5 file is kept, the dataset written again
    assert (out / "hdf5" / "press-button.hdf5").stat().st_mtime_ns == recorded
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["lerobot"]["episodes"] == 1
    assert not (out / ".lerobot-partial").exists()


def test_a_state_without_a_scene_part_is_refused():
    with pytest.raises(ExportError, match="no scene part after its first 4"):
        features("tabletop", 4, 4, {})
