"""The DynaGuide baseline: its dynamics model, its guidance signal, its checkpoint, its runner."""

import json
import shutil

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

from vls.envs.tabletop.env import TabletopEnv
from vls.evaluation.dynaguide import (
    TABLETOP_FEATURES,
    DynaGuideObjective,
    guidance_value,
    load_dynamics,
    sanity_check,
    scene_feature_index,
    train_dynamics,
)
from vls.evaluation.episode import EpisodeSpec, run_episode
from vls.training import checkpoint


def _collect(out, tasks, n, seed):
    from vls.envs.demos import collect

    collect(lambda name: TabletopEnv(name), tasks, n, seed, out, "tabletop", "none", noise=0.1,
            progress=False)


def test_guidance_is_the_reference_logsumexp():
    goals = torch.tensor([[0.0, 0.0], [3.0, 4.0]])
    pred = torch.tensor([[0.0, 0.0], [30.0, 40.0]])
    v = guidance_value(pred, goals, alpha=5.0)
    assert torch.allclose(v, torch.logsumexp(-torch.cdist(goals, pred) / 5.0, dim=0))
    assert v[0] > v[1]


def test_on_held_out_demos_the_expert_scores_above_base_and_the_gradient_points_to_it(tmp_path):
    """The check that would have caught the old bug (a flat reward, a gradient at random): at
    the start of held-out demonstrations (seeds the model never saw), where the play policy does
    not yet know which task is wanted, the expert's chunk scores above the base policy's samples
    and dG/da at the samples points towards the expert's chunk."""
    _collect(tmp_path / "held", ["open-drawer", "lift-red", "press-button", "lever-up"], 2, 3000)
    r = sanity_check(load_dynamics("tabletop-dynamics"), checkpoint.load("tabletop-play-diffusion"),
                     tmp_path / "held", until=32)
    assert r["win"] > 0.55 and r["margin"] > 0 and r["cosine"] > 0.05, r


def test_training_saves_a_checked_model(tmp_path):
    _collect(tmp_path / "d", ["press-button", "lift-red"], 3, 0)
    _collect(tmp_path / "g", ["press-button", "lift-red"], 2, 100)
    meta = train_dynamics(tmp_path / "d", tmp_path / "g", tmp_path / "m", steps=200,
                          progress=False)
    assert meta["val_loss"] < meta["first_loss"] and meta["tasks"] == ["lift-red", "press-button"]
    assert meta["play_demos"] == {"lift-red": 3, "press-button": 3}
    dyn = load_dynamics(tmp_path / "m")
    assert dyn.goals["lift-red"].shape == (2, 13)
    # goal embeddings are the embeddings of the goal demonstrations' last observations
    from vls.training.data import read_episodes

    last = [s[-1] for s, _, t in read_episodes(tmp_path / "g") if t == "lift-red"]
    assert torch.allclose(dyn.goals["lift-red"], dyn.embed(torch.tensor(np.stack(last))))
    with pytest.raises(ValueError, match="no goal examples"):
        DynaGuideObjective(dyn, "open-drawer", None)
    assert dyn.meta["features"] == list(TABLETOP_FEATURES) and dyn.meta["suite"] == "tabletop"
    # the embedding reads the state entries the checkpoint names, whatever the suite
    three = load_dynamics(train_dynamics(tmp_path / "d", tmp_path / "g", tmp_path / "m3",
                                         steps=20, progress=False, features=[4, 5, 6])
                          and tmp_path / "m3")
    assert three.goals["lift-red"].shape == (2, 3)
    assert torch.allclose(three.goals["lift-red"], three.embed(torch.tensor(np.stack(last))))
    bad = tmp_path / "bad"
    shutil.copytree(tmp_path / "m", bad)
    data = bytearray((bad / "model.safetensors").read_bytes())
    data[-5] ^= 0xFF
    (bad / "model.safetensors").write_bytes(bytes(data))
    with pytest.raises(checkpoint.CheckpointError, match="hash"):
        load_dynamics(bad)
    meta["format"] = "something"
    (bad / "config.json").write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="not a vls-dynamics"):
        load_dynamics(bad)


def test_the_bundled_model_was_trained_on_the_play_data():
    meta = load_dynamics("tabletop-dynamics").meta
    # 120 collected per task, as for the play policy (a failed expert episode is dropped)
    assert min(meta["play_demos"].values()) >= 115 and len(meta["play_demos"]) == 16
    assert meta["noised"] and meta["alpha"] == 30.0 and meta["scale"] == 1.5


def test_dynaguide_episode_and_suite_check():
    rec = run_episode(EpisodeSpec("tabletop", "open-drawer", "position", 2, "dynaguide",
                                  "tabletop-play-diffusion", max_steps=16), trace=True)
    assert rec["stages"] == 1 and len(rec["trace"]) == 2 and rec["reward_synthesis_calls"] == 0
    assert all(np.isfinite(r["guidance"]) and r["grad_rms"] > 0 for r in rec["trace"])
    assert "tabletop-dynamics" not in checkpoint.bundled_names()  # not a policy


def test_a_suite_without_a_dynamics_model_is_a_clear_error(monkeypatch):
    from vls.evaluation import episode

    monkeypatch.setattr(episode, "DYNAMICS", "{suite}-no-such-dynamics")
    with pytest.raises(ValueError, match="dynamics model of the metaworld"):
        run_episode(EpisodeSpec("metaworld", "reach", "none", 0, "dynaguide",
                                "metaworld-reach-diffusion", max_steps=8))


def test_on_libero_the_embedding_is_where_the_objects_and_fixtures_are():
    """Each object's position and each fixture joint of the task's state layout; not the arm,
    not the quaternions."""
    pytest.importorskip("libero")
    from vls.envs.suites import get_suite

    task = "pick-up-the-black-bowl-on-the-stove-and-place-it-on-the-plate"
    index = scene_feature_index("libero-spatial", task)
    env = get_suite("libero-spatial").make_env(task, "none")
    try:
        slices, fields = env.state_slices(), env.state_fields()
    finally:
        env.close()
    named = {i: name for name, sl in slices.items() for i in range(sl.start, sl.stop)}
    picked = {named[i] for i in index}
    objects = {n for n, k in fields if n.endswith("_pos") and n not in ("eef_pos", "joint_pos")}
    joints = {n for n, k in fields if k == 1}
    assert picked == objects | joints and len(index) == 3 * len(objects) + len(joints)
    with pytest.raises(ValueError, match="no DynaGuide scene features"):
        scene_feature_index("calvin")


def test_the_bundled_libero_model_and_its_check_on_a_language_conditioned_policy(tmp_path):
    """libero-spatial-dynamics: trained on the policy's own demonstrations (seeds 25-49 and
    75-99), goals from the dev layouts; `sanity_check` gives the instruction-conditioned policy
    its task's instruction (it failed on the condition's width before)."""
    pytest.importorskip("libero")
    from vls.envs.demos import collect
    from vls.envs.suites import get_suite

    dyn = load_dynamics("libero-spatial-dynamics")
    assert dyn.meta["suite"] == "libero-spatial" and len(dyn.meta["play_demos"]) == 10
    assert min(dyn.meta["play_demos"].values()) >= 45 and len(dyn.goals) == 10
    task = "pick-up-the-black-bowl-on-the-stove-and-place-it-on-the-plate"
    suite = get_suite("libero-spatial")
    collect(lambda name: suite.make_env(name, "none"), [task], 1, 20, tmp_path, "libero-spatial",
            "none", noise=0.1, progress=False)
    r = sanity_check(dyn, checkpoint.load("libero-spatial-diffusion"), tmp_path, until=17,
                     samples=2)
    assert set(r["tasks"]) == {task} and all(np.isfinite(r[k]) for k in ("win", "margin",
                                                                         "cosine"))


def test_the_bundled_goal_model_reads_the_goal_scene_s_objects_and_joints():
    """libero-goal-dynamics: the goal suite's play demonstrations (every task; the stove's 29
    are its fewest), goal embeddings for every task, and the embedding's state indices are the
    goal scene's object positions and fixture joints (one scene for all ten tasks)."""
    pytest.importorskip("libero")
    dyn = load_dynamics("libero-goal-dynamics")
    assert dyn.meta["suite"] == "libero-goal" and len(dyn.meta["play_demos"]) == 10
    assert min(dyn.meta["play_demos"].values()) >= 29 and len(dyn.goals) == 10
    assert dyn.meta["features"] == scene_feature_index("libero-goal")
    g = next(iter(dyn.goals.values()))
    assert g.shape[1] == dyn.meta["embed_dim"] == len(dyn.meta["features"])


def test_the_bundled_object_model_reads_the_floor_scene_s_seven_objects():
    """libero-object-dynamics: every task's play demonstrations (the tomato sauce's 43 are the
    fewest), goal embeddings for every task, and an embedding of the seven objects' positions
    (the floor scene has no fixture joints)."""
    pytest.importorskip("libero")
    dyn = load_dynamics("libero-object-dynamics")
    assert dyn.meta["suite"] == "libero-object" and len(dyn.meta["play_demos"]) == 10
    assert min(dyn.meta["play_demos"].values()) >= 43 and len(dyn.goals) == 10
    assert dyn.meta["features"] == scene_feature_index("libero-object")
    assert dyn.meta["embed_dim"] == 21  # 7 objects x (x, y, z)


def test_the_bundled_metaworld_model_reads_the_hand_and_the_objects():
    """metaworld-dynamics: one model over the seven tasks' own training demonstrations (push
    has 200, the others 50), goal embeddings for each task, and an embedding of the hand's and
    the two objects' positions (reach moves only the hand)."""
    from vls.evaluation.dynaguide import METAWORLD_FEATURES

    dyn = load_dynamics("metaworld-dynamics")
    assert dyn.meta["suite"] == "metaworld" and len(dyn.meta["play_demos"]) == 7
    assert dyn.meta["play_demos"]["push"] >= 190 and min(dyn.meta["play_demos"].values()) >= 45
    assert len(dyn.goals) == 7 and min(len(g) for g in dyn.goals.values()) >= 15
    assert dyn.meta["features"] == list(METAWORLD_FEATURES) == scene_feature_index("metaworld")
    assert {0, 1, 2, 4, 5, 6} <= set(METAWORLD_FEATURES) and 36 not in METAWORLD_FEATURES


def test_on_moved_metaworld_objects_the_guidance_points_to_the_expert(tmp_path):
    """Under `position`, on held-out demonstrations (seeds 3000-3001, outside the play and goal
    seeds), dG/da at each task policy's samples points towards the expert's chunk: mean cosine
    0.10 over these four tasks when measured (0.09 over all seven on dev seeds 1000-1002; in
    distribution it is about 0, where the task policies' own samples already do the task)."""
    from vls.envs.demos import collect
    from vls.envs.suites import get_suite

    tasks = ["push", "reach", "pick-place", "door-open"]
    suite = get_suite("metaworld")
    collect(lambda name: suite.make_env(name, "position"), tasks, 2, 3000, tmp_path, "metaworld",
            "position", noise=0.1, progress=False)
    dyn = load_dynamics("metaworld-dynamics")
    cos = [sanity_check(dyn, checkpoint.load(f"metaworld-{t}-diffusion"), tmp_path,
                        tasks=[t])["cosine"] for t in tasks]
    assert np.mean(cos) > 0.05 and min(cos) > 0, cos


def test_a_metaworld_dynaguide_episode_guides_every_chunk():
    rec = run_episode(EpisodeSpec("metaworld", "push", "position", 1000, "dynaguide",
                                  "metaworld-push-diffusion", max_steps=16), trace=True)
    assert rec["keypoint_source"] == "oracle" and len(rec["trace"]) == 2
    assert all(np.isfinite(r["guidance"]) and r["grad_rms"] > 0 for r in rec["trace"])
