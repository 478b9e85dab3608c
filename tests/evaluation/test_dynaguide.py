"""The DynaGuide-style baseline: its dynamics model, its goal reward, its checkpoint."""

import json
import shutil

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

from vls.envs.tabletop.env import TabletopEnv
from vls.evaluation.dynaguide import DynaGuideObjective, load_dynamics, train_dynamics
from vls.evaluation.episode import EpisodeSpec, action_space, run_episode
from vls.training import checkpoint


def test_the_goal_reward_prefers_the_expert_s_next_chunk():
    dyn = load_dynamics("tabletop-dynamics")
    space = action_space("tabletop", checkpoint.load("tabletop-play-diffusion"))
    wins = 0
    for seed in range(4):
        env = TabletopEnv("open-drawer")
        obs0, _ = env.reset(seed=seed)
        expert = env.expert(seed)
        obs = obs0
        for _ in range(30):  # the hand is at the handle
            obs, *_ = env.step(expert.get_action(obs))
        state = obs.copy()
        chunk = []
        for _ in range(16):
            a = expert.get_action(obs)
            chunk.append(a)
            obs, *_ = env.step(a)
        good = torch.tensor(np.stack(chunk))
        bad = good.clone()
        bad[:, :3] *= -1  # the same motion, the other way
        objective = DynaGuideObjective(dyn, "open-drawer", lambda s=state: s, obs0)
        reward = objective.stage_reward(0, space, torch.tensor(state[:3]))
        r = reward(_normalise(space, torch.stack([good, bad])))  # chunks in policy units
        wins += int(r[0] > r[1])
    assert wins >= 3


def _normalise(space, chunk):
    scale = torch.tensor(space.normalizer.scale)
    return (chunk - torch.tensor(space.normalizer.offset)) / scale


def test_training_saves_a_checked_model(tmp_path):
    from vls.envs.demos import collect

    collect(lambda n: TabletopEnv(n), ["press-button", "lift-red"], 3, 0, tmp_path / "d",
            "tabletop", "none", noise=0.1, progress=False)
    meta = train_dynamics(tmp_path / "d", tmp_path / "m", steps=200, progress=False)
    assert meta["val_loss"] < meta["first_loss"] and meta["tasks"] == ["lift-red", "press-button"]
    dyn = load_dynamics(tmp_path / "m")
    assert set(dyn.goals) == {"lift-red", "press-button"} and dyn.goals["lift-red"].shape[1] == 13
    with pytest.raises(ValueError, match="no goal examples"):
        DynaGuideObjective(dyn, "open-drawer", lambda: None, np.zeros(41))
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


def test_dynaguide_episode_and_suite_check():
    rec = run_episode(EpisodeSpec("tabletop", "open-drawer", "position", 2, "dynaguide",
                                  "tabletop-play-diffusion", max_steps=16), trace=True)
    assert rec["stages"] == 1 and len(rec["trace"]) == 2 and rec["reward_synthesis_calls"] == 0
    assert "tabletop-dynamics" not in checkpoint.bundled_names()  # not a policy
    with pytest.raises(ValueError, match="dynamics model of the metaworld"):
        run_episode(EpisodeSpec("metaworld", "reach", "none", 0, "dynaguide",
                                "metaworld-reach-diffusion", max_steps=8))
