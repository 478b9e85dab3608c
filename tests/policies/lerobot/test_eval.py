"""`vls eval --policy lerobot:PATH`: a saved LeRobot DiffusionPolicy on the tabletop suite."""

import json

import numpy as np
import pytest
import torch

from tests.policies.lerobot.helpers import vlr

pytest.importorskip("metaworld", reason="the tabletop suite needs the sim extra (make lerobot)")

from lerobot.configs.types import FeatureType, PolicyFeature

from vls.evaluation import episode
from vls.evaluation.lerobot_policy import LeRobotPolicyError, load_lerobot
from vls.policies.base import DenoisingPolicy
from vls.training.checkpoint import build_policy
from vls.training.runner import PolicyRunner

ROBOT, SCENE, ACT = 4, 37, 4  # the tabletop's state: tcp xyz + gripper | 37 scene numbers
TASK, SEED = "open-drawer", 1000


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Two shared cores: torch's default two threads spin against each other."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def save_policy(directory, scheduler="DDIM", robot=ROBOT, scene=SCENE, act=ACT, processors=True):
    """A tiny random state-based DiffusionPolicy and its processors, saved as LeRobot does."""
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors

    cfg = DiffusionConfig(
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (robot,)),
                        "observation.environment_state": PolicyFeature(FeatureType.ENV,
                                                                       (scene,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (act,))},
        horizon=16, n_obs_steps=2, n_action_steps=8, down_dims=(32, 64),
        diffusion_step_embed_dim=32, kernel_size=3, n_groups=8, num_inference_steps=8,
        num_train_timesteps=100, noise_scheduler_type=scheduler, device="cpu")
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg).eval()
    # real units away from [-1, 1], so a missing or misplaced unnormalisation shows
    stats = {"observation.state": {"min": torch.tensor([-0.5, 0.15, 0.0, 0.0])[:robot],
                                   "max": torch.tensor([0.5, 1.0, 0.5, 0.1])[:robot]},
             "observation.environment_state": {"mean": torch.full((scene,), 0.2),
                                               "std": torch.full((scene,), 0.3)},
             "action": {"min": torch.tensor([-0.5, -1.0, -0.2, -1.0])[:act],
                        "max": torch.tensor([1.0, 0.5, 0.8, 1.0])[:act]}}
    pre, post = make_diffusion_pre_post_processors(cfg, dataset_stats=stats)
    policy.save_pretrained(directory)
    if processors:
        pre.save_pretrained(directory)
        post.save_pretrained(directory)
    return directory


@pytest.fixture(scope="module", params=["DDIM", "DDPM"])
def saved(request, tmp_path_factory):
    return save_policy(tmp_path_factory.mktemp(f"lerobot-{request.param}"), request.param)


def lerobots_own(directory):
    """The policy and processors loaded by LeRobot itself, as its users do."""
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    policy = DiffusionPolicy.from_pretrained(str(directory))
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(directory))
    return policy, pre, post


def lerobot_batch(obs):
    state = torch.tensor(obs, dtype=torch.float32)
    return {"observation.state": state[:ROBOT], "observation.environment_state": state[ROBOT:]}


def vls_eval(*argv):
    """`vls eval ARGV`: the eval subcommand's own parser and function. (Not `vls.cli.main`: the
    full `vls` parser also imports vls.serve, which needs the serve extra's msgpack, not installed
    in .venv-lerobot.)"""
    import argparse

    from vls import cli
    from vls.evaluation.cli import add_parsers

    parser = argparse.ArgumentParser(prog="vls")
    add_parsers(parser.add_subparsers(required=True), cli._positive, cli._non_negative)
    args = parser.parse_args(["eval", *argv])
    return args.func(args)


def test_base_through_vls_eval_is_lerobots_select_action(saved, monkeypatch):
    """The `base` episode of run_episode executes, action for action, what LeRobot's
    select_action returns on the same observations after torch.manual_seed(seed): the runner's
    generator and the global RNG seeded alike give one stream, and nothing else draws from it."""
    from vls.envs.tabletop.env import TabletopEnv

    seen = []  # (observation the policy saw, action executed)
    reset, step = TabletopEnv.reset, TabletopEnv.step

    def recording_reset(self, *a, **k):
        out = reset(self, *a, **k)
        seen.append([out[0], None])
        return out

    def recording_step(self, action):
        seen[-1][1] = np.array(action)
        out = step(self, action)
        seen.append([out[0], None])
        return out

    monkeypatch.setattr(TabletopEnv, "reset", recording_reset)
    monkeypatch.setattr(TabletopEnv, "step", recording_step)
    spec = episode.EpisodeSpec("tabletop", TASK, "none", SEED, "base", f"lerobot:{saved}",
                               max_steps=16)
    rec = episode.run_episode(spec)
    assert rec["steps"] == 16 and len(rec["chunk_ms"]) == 2  # two chunks of 8
    policy, pre, post = lerobots_own(saved)
    policy.reset()
    torch.manual_seed(SEED)
    for obs, action in seen[:16]:
        expected = post(policy.select_action(pre(lerobot_batch(obs))))[0].numpy()
        assert np.array_equal(action, expected)


def test_the_checkpoint_is_lerobots_policy_in_its_units(saved):
    ckpt = load_lerobot(f"lerobot:{saved}", "tabletop")
    cfg = ckpt.config
    assert (cfg.horizon, cfg.n_obs, cfg.n_action_steps, cfg.obs_dim, cfg.action_dim) == \
        (16, 2, 8, ROBOT + SCENE, ACT)
    view = ckpt.policy()
    assert isinstance(view, DenoisingPolicy) and isinstance(view, vlr.LeRobotDiffusion)
    # the runner's condition is DiffusionPolicy's global_cond
    runner = PolicyRunner(ckpt, 0)
    states = [np.random.default_rng(k).normal(size=ROBOT + SCENE).astype(np.float32)
              for k in range(2)]
    for s in states:
        runner.history.append(s)
    pre = ckpt.preprocessor
    batch = [pre(lerobot_batch(s)) for s in states]
    stacked = {k: torch.stack([b[k] for b in batch], dim=1) for k in lerobot_batch(states[0])}
    expected = ckpt.lerobot_policy.diffusion._prepare_global_conditioning(stacked)
    assert torch.equal(runner.condition(), expected)
    # the controller's steered sampler (build_policy with steer_eta) is the view with that eta
    eta = 0.5 if cfg.sampler == "ddim" else 0.0
    steered = build_policy(cfg.replace(eta=eta), ckpt.network)
    ours = steered.sample(expected, 3, torch.Generator().manual_seed(4))
    theirs = vlr.LeRobotDiffusion(ckpt.lerobot_policy, eta=eta).sample(
        expected, 3, torch.Generator().manual_seed(4))
    assert torch.equal(ours, theirs)
    # rewards decode the chunk from the current step on, in LeRobot's real units
    space = episode.action_space("tabletop", ckpt)
    chunk = torch.rand(1, 16, ACT) * 2 - 1
    real = ckpt.postprocessor(chunk[0, 1:])
    assert torch.allclose(space.space.normalizer.unnormalize(chunk[:, 1:])[0], real, atol=1e-6)
    assert torch.equal(ckpt.normalizer.unact(chunk[0]), real)
    traj = space.decode(chunk, torch.zeros(3))
    assert traj.positions.shape == (1, 16, 3)  # the current point + 15 actions from now


def test_vls_eval_cli_runs_base_vls_and_no_prior(tmp_path, capsys):
    directory = save_policy(tmp_path / "policy")
    out = tmp_path / "run"
    rc = vls_eval("--suite", "tabletop", "--tasks", TASK, "--policy", f"lerobot:{directory}",
                  "--methods", "base,vls,no-prior", "--episodes", "1", "--max-steps", "16",
                  "--out", str(out), "--json")
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    summary = json.loads(captured.out)  # LeRobot's load-time prints do not reach stdout
    assert set(summary["methods"]) == {"base", "vls", "no-prior"}
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert sorted(r["method"] for r in records) == ["base", "no-prior", "vls"]
    for r in records:
        assert r["steps"] == 16 and r["policy"] == f"lerobot:{directory}"
        assert r["program_error"] is None and len(r["chunk_ms"]) == 2
    steered = [r for r in records if r["method"] != "base"]
    assert all(r["stages"] >= 1 and r["reward_failures"] == 0 for r in steered)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"robot": 4, "scene": 30}, r"observation.environment_state \(30,\) \+ observation.state "
                                r"\(4,\) do not add up to the tabletop suite's state, shape "
                                r"\(41,\)"),
    ({"act": 3}, r"action has shape \(3,\), the tabletop suite's actions have shape \(4,\)"),
    ({"processors": False}, "missing policy_preprocessor.json, policy_postprocessor.json"),
])
def test_what_does_not_fit_the_suite_is_refused_clearly(tmp_path, kwargs, message):
    directory = save_policy(tmp_path / "policy", **kwargs)
    with pytest.raises(LeRobotPolicyError, match=message):
        load_lerobot(f"lerobot:{directory}", "tabletop")


def test_the_cli_reports_a_mismatch_as_an_error(tmp_path, capsys):
    directory = save_policy(tmp_path / "policy", act=3)
    rc = vls_eval("--suite", "tabletop", "--tasks", TASK, "--policy", f"lerobot:{directory}",
                  "--methods", "base", "--episodes", "1", "--max-steps", "2",
                  "--out", str(tmp_path / "run"))
    assert rc == 1
    assert "error:" in capsys.readouterr().err


def test_a_scheduler_vls_cannot_build_is_refused(tmp_path):
    directory = save_policy(tmp_path / "policy")
    cfg_file = directory / "config.json"
    cfg = json.loads(cfg_file.read_text())
    cfg["beta_schedule"] = "linear"
    cfg_file.write_text(json.dumps(cfg))
    with pytest.raises(LeRobotPolicyError, match="betas"):
        load_lerobot(f"lerobot:{directory}", "tabletop")


def test_vls_eval_steers_a_lerobot_policy_from_grounded_keypoints(tmp_path, capsys):
    # the protocol's default for tables: keypoints from the RGB-D views (the grounding extra)
    directory = save_policy(tmp_path / "policy")
    out = tmp_path / "run"
    rc = vls_eval("--suite", "tabletop", "--tasks", TASK, "--policy", f"lerobot:{directory}",
                  "--methods", "vls", "--episodes", "1", "--max-steps", "16",
                  "--keypoints", "grounding", "--out", str(out), "--json")
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    (record,) = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert record["keypoint_source"] == "grounding" and len(record["grounding_ms"]) >= 2
    assert record["program_error"] is None and record["reward_failures"] == 0
