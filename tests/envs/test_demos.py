import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

pytest.importorskip("metaworld")

from vls.envs.demos import DemoFileError, collect, load_demos
from vls.envs.metaworld import MetaWorldEnv


def test_collect_round_trip(tmp_path):
    summary = collect(lambda n: MetaWorldEnv(n), ["reach"], 2, 5, tmp_path, "metaworld", "none",
                      noise=0.1, render=True, progress=False)
    assert summary == {"suite": "metaworld", "out": str(tmp_path),
                       "tasks": {"reach": {"episodes": 2, "success": 2}}}
    attrs, eps = load_demos(tmp_path / "reach.hdf5")
    assert attrs["task"] == "reach" and attrs["noise"] == 0.1
    assert [e.seed for e in eps] == [5, 6] and all(e.success for e in eps)
    e = eps[0]
    assert e.actions.shape[1] == 4 and e.obs["state"].shape == (len(e.actions), 39)
    assert e.obs["corner2_rgb"].shape == (len(e.actions), 224, 224, 3)
    assert e.dones[-1] == 1 and e.dones[:-1].sum() == 0
    assert np.allclose(e.obs["state"][0, :2], e.obs["ee_pos"][0, :2], atol=0.01)  # tcp below hand


def test_hold_records_steps_after_success(tmp_path):
    collect(lambda n: MetaWorldEnv(n), ["reach"], 1, 5, tmp_path / "a", "metaworld", "none",
            progress=False)
    collect(lambda n: MetaWorldEnv(n), ["reach"], 1, 5, tmp_path / "b", "metaworld", "none",
            progress=False, hold=7)
    a = load_demos(tmp_path / "a/reach.hdf5")[1][0]
    attrs, (b,) = load_demos(tmp_path / "b/reach.hdf5")
    assert attrs["hold"] == 7 and b.success
    assert len(b.actions) == len(a.actions) + 7
    assert np.array_equal(b.actions[: len(a.actions)], a.actions)  # the same run, continued
    assert b.dones.sum() == 8 and b.dones[len(a.actions) - 1] == 1


def test_noise_varies_the_demonstrations(tmp_path):
    a = collect(lambda n: MetaWorldEnv(n), ["reach"], 1, 0, tmp_path / "a", "metaworld", "none",
                noise=0.0, progress=False)
    b = collect(lambda n: MetaWorldEnv(n), ["reach"], 1, 0, tmp_path / "b", "metaworld", "none",
                noise=0.3, progress=False)
    assert a["tasks"]["reach"]["success"] == b["tasks"]["reach"]["success"] == 1
    ea = load_demos(tmp_path / "a/reach.hdf5")[1][0]
    eb = load_demos(tmp_path / "b/reach.hdf5")[1][0]
    assert not np.array_equal(ea.actions[:5], eb.actions[:5])


def test_collect_again_keeps_finished_files_and_redoes_changed_ones(tmp_path):
    made = []

    def make(name):
        made.append(name)
        return MetaWorldEnv(name)

    collect(make, ["reach"], 1, 5, tmp_path, "metaworld", "none", noise=0.1, progress=False)
    before = (tmp_path / "reach.hdf5").stat().st_mtime_ns
    again = collect(make, ["reach", "button-press"], 1, 5, tmp_path, "metaworld", "none",
                    noise=0.1, progress=False)
    assert made == ["reach", "button-press"]  # reach was not recorded twice
    assert again["tasks"]["reach"] == {"episodes": 1, "success": 1, "resumed": True}
    assert "resumed" not in again["tasks"]["button-press"]
    assert (tmp_path / "reach.hdf5").stat().st_mtime_ns == before
    collect(make, ["reach"], 1, 5, tmp_path, "metaworld", "none", noise=0.2, progress=False)
    assert made[-1] == "reach" and load_demos(tmp_path / "reach.hdf5")[0]["noise"] == 0.2
    collect(make, ["reach"], 2, 5, tmp_path, "metaworld", "none", noise=0.2, progress=False)
    assert len(load_demos(tmp_path / "reach.hdf5")[1]) == 2


def test_corrupt_partial_and_foreign_files(tmp_path):
    with pytest.raises(DemoFileError, match="no such file"):
        load_demos(tmp_path / "none.hdf5")
    (tmp_path / "x.hdf5.partial").write_bytes(b"half")
    with pytest.raises(DemoFileError, match="did not finish"):
        load_demos(tmp_path / "x.hdf5")
    (tmp_path / "junk.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 64)
    with pytest.raises(DemoFileError, match="corrupt or incomplete"):
        load_demos(tmp_path / "junk.hdf5")
    with h5py.File(tmp_path / "other.hdf5", "w") as f:
        f.create_group("images")
    with pytest.raises(DemoFileError, match="not a demonstration file"):
        load_demos(tmp_path / "other.hdf5")


def test_cli_tasks_and_collect(tmp_path):
    run = subprocess.run([sys.executable, "-m", "vls.cli", "tasks", "--suite", "metaworld",
                          "--json"], capture_output=True, text=True, timeout=120)
    out = json.loads(run.stdout)
    assert out["suite"] == "metaworld" and len(out["tasks"]) >= 7
    assert {"name", "group", "instructions"} <= set(out["tasks"][0])
    run = subprocess.run([sys.executable, "-m", "vls.cli", "collect", "--suite", "metaworld",
                          "--tasks", "button-press", "--episodes", "1", "--ood", "position",
                          "--out", str(tmp_path), "--json"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["tasks"] == {"button-press": {"episodes": 1, "success": 1}}
    bad = subprocess.run([sys.executable, "-m", "vls.cli", "collect", "--suite", "metaworld",
                          "--tasks", "juggle", "--out", str(tmp_path)], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "unknown task" in bad.stderr


def test_bench_envs_smoke():
    run = subprocess.run([sys.executable, "-m", "vls.cli", "bench", "envs", "--suite",
                          "metaworld", "--tasks", "reach", "--episodes", "1", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert out["success"]["metaworld"]["reach"] == {"none": 1, "position": 1}
    assert set(out["speed"]["metaworld"]) == {"steps_per_s", "steps_per_s_rgb",
                                              "steps_per_s_rgbd_seg", "rgb_ms_per_frame",
                                              "rgbd_seg_ms_per_frame"}


def test_workers_record_the_same_episodes(tmp_path):
    from functools import partial

    from vls.envs.tabletop.env import TabletopEnv

    make = partial(TabletopEnv, ood="none")
    one = collect(make, ["lift-red", "open-drawer"], 2, 0, tmp_path / "a", "tabletop", "none",
                  progress=False)
    two = collect(make, ["lift-red", "open-drawer"], 2, 0, tmp_path / "b", "tabletop", "none",
                  progress=False, workers=2)
    assert one["tasks"] == two["tasks"]
    for task in ("lift-red", "open-drawer"):
        a, b = (load_demos(tmp_path / d / f"{task}.hdf5")[1] for d in "ab")
        assert [e.seed for e in b] == [0, 1]
        assert all(np.array_equal(x.actions, y.actions) for x, y in zip(a, b, strict=True))


def test_collect_format_lerobot_without_lerobot_is_a_clear_error(tmp_path, capsys):
    import importlib.util

    from vls.cli import main

    if importlib.util.find_spec("lerobot") is not None:
        pytest.skip("lerobot is installed here (tests/policies/lerobot/test_dataset.py)")
    rc = main(["collect", "--suite", "tabletop", "--tasks", "press-button", "--episodes", "1",
               "--format", "lerobot", "--out", str(tmp_path / "ds")])
    assert rc == 1
    assert "--format lerobot needs LeRobot" in capsys.readouterr().err
    assert not (tmp_path / "ds").exists()  # refused before recording anything


def test_bench_envs_closes_every_env_it_makes(monkeypatch):
    # A LIBERO env holds its simulator and renderer (~200 MB); a suite's bench makes 50 of them
    # and ran out of memory when none was closed
    from types import SimpleNamespace

    from vls.evaluation import bench_envs

    made = []

    class Env:
        max_steps = 3

        def __init__(self, task, ood):
            self.closed = False
            made.append(self)

        def reset(self, seed):
            return None, {}

        def expert(self, seed):
            return SimpleNamespace(get_action=lambda obs: None)

        def step(self, action):
            return None, 0.0, True, False, {}

        def close(self):
            self.closed = True

    suite = SimpleNamespace(tasks={"a": None, "b": None}, ood_kinds=("none", "position"),
                            make_env=Env)
    monkeypatch.setattr(bench_envs, "get_suite", lambda name: suite)
    assert bench_envs.success("fake", episodes=2) == {"a": {"none": 2, "position": 2},
                                                       "b": {"none": 2, "position": 2}}
    assert len(made) == 4 and all(e.closed for e in made)


def test_bench_envs_counts_the_asked_seeds_and_perturbations_and_names_the_failed_seeds(
        monkeypatch):
    from types import SimpleNamespace

    from vls.evaluation import bench_envs

    made = []

    class Env:  # the expert succeeds on even seeds only, on every perturbation
        max_steps = 3

        def __init__(self, task, ood):
            made.append((task, ood))

        def reset(self, seed):
            self.seed = seed
            return None, {}

        def expert(self, seed):
            return SimpleNamespace(get_action=lambda obs: None)

        def step(self, action):
            return None, 0.0, self.seed % 2 == 0, False, {}

        def close(self):
            pass

    suite = SimpleNamespace(tasks={"a": None}, ood_kinds=("none", "position", "task"),
                            make_env=Env)
    monkeypatch.setattr(bench_envs, "get_suite", lambda name: suite)
    failed: dict = {}
    table = bench_envs.success("fake", episodes=3, oods=["none", "task"], seed=5, failed=failed)
    assert table == {"a": {"none": 1, "task": 1}}  # seeds 5, 6, 7: only 6 succeeds
    assert failed == {"a": {"none": [5, 7], "task": [5, 7]}}
    assert made == [("a", "none"), ("a", "task")]  # position was not asked for
    with pytest.raises(ValueError, match=r"unknown perturbation.*juggle"):
        bench_envs.run(episodes=1, suites=("fake",), oods=["juggle"], measure_speed=False)
    out = bench_envs.run(episodes=2, suites=("fake",), oods=["position"], seed=0,
                         measure_speed=False)
    assert out["speed"] == {} and out["success"] == {"fake": {"a": {"position": 1}}}
    assert out["failed"] == {"fake": {"a": {"position": [1]}}} and out["seed"] == 0


def test_bench_envs_cli_refuses_an_unknown_perturbation(capsys):
    from vls.cli import main

    rc = main(["bench", "envs", "--suite", "metaworld", "--ood", "none,sideways", "--no-speed",
               "--episodes", "1", "--json"])
    assert rc == 2
    assert "unknown perturbation(s) sideways for metaworld" in capsys.readouterr().err
