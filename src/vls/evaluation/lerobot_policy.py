"""`vls eval --policy lerobot:PATH`: a LeRobot policy as the evaluation's base policy.

`load_lerobot(path, suite)` loads what LeRobot's `save_pretrained` writes into one folder (the
policy's `config.json` + `model.safetensors`, and its `policy_preprocessor.json` /
`policy_postprocessor.json` pipelines with their state files) and returns a `LeRobotCheckpoint`,
which `PolicyRunner`, `VLSController`, `action_space` and `unlearned_prior` use as they use a vls
`Checkpoint`:

- `config`: a `TrainConfig` with the sampling fields taken from the LeRobot config (`horizon`,
  `n_obs` = n_obs_steps, `n_action_steps`, `obs_dim`, `action_dim`, `sampler`,
  `num_train_timesteps`, `num_steps` = num_inference_steps, `eta` 0); its training fields are
  unused.
- `normalizer`: LeRobot's own processors. `obs(states [n_obs, S])` is the preprocessor on
  `{"observation.state": states[:, :P], "observation.environment_state": states[:, P:]}`,
  concatenated back (so the runner's flattened condition `[1, n_obs * S]` is exactly
  DiffusionPolicy's `global_cond`, which concatenates state and environment state per step).
  `unact(chunk [T, A])` drops the chunk's `n_obs_steps - 1` past steps (DiffusionPolicy's chunk
  starts there, `generate_actions` keeps `[n_obs_steps - 1:]`) and runs the postprocessor: the
  runner then queues the first `n_action_steps`, as `select_action` does. `act_low` /
  `act_high`: the unnormaliser at -1 and +1, so `Normalizer.from_min_max` reproduces its affine
  map whatever its mode (min-max, mean-std, quantiles).
- `policy()`: `LeRobotDiffusion`, the `DenoisingPolicy` view of the policy (LeRobot's unet and its
  own copy of LeRobot's scheduler): the `base` method's sampler.
- `network`: LeRobot's unet as a vls `DenoiserNetwork`, which `build_policy` (the controller's
  steered sampler, with `steer_eta`) and `unlearned_prior` (no-prior) put under vls's scheduler
  of the same kind and `num_train_timesteps`. Loading checks that this scheduler is LeRobot's own
  (same betas, clipping, spacing), so steered and no-prior methods sample with the policy's own
  schedule; a policy whose scheduler differs is refused.
- `reward_space(space)`: the reward's decoding over the same current-step slice (`FromStep`).

Supported: a LeRobot DiffusionPolicy without images (epsilon prediction, DDPM or DDIM) whose
inputs are `observation.state` `(P,)` and `observation.environment_state` `(E,)` with P + E the
suite's state size (the suite's state vector is split there; on the tabletop, e.g., P = 4: tcp
xyz and gripper, and E = 37, the scene; LeRobot's DiffusionPolicy
requires an image or an environment state besides `observation.state`), and whose `action` has
the suite's action size. Anything else is refused with a `LeRobotPolicyError` naming the
mismatch. Runs on the CPU.

RNG: `base` through this path samples with the runner's own generator (`PolicyRunner`, seeded
with the episode's seed), LeRobot's `select_action` with torch's global RNG; a generator and the
global RNG seeded with the same seed give the same stream, so after `torch.manual_seed(seed)`
`select_action` returns bit for bit the actions of `base` on the same observations.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from vls.rewards.decoding import DeltaEEF, Trajectory
from vls.training.checkpoint import CheckpointError
from vls.training.config import TrainConfig

if TYPE_CHECKING:  # vls.policies.lerobot imports lerobot, which .venv does not have
    from vls.policies.lerobot.diffusion import LeRobotUnet

PREFIX = "lerobot:"
STATE, ENV, ACTION = "observation.state", "observation.environment_state", "action"
PRE_FILE, POST_FILE = "policy_preprocessor.json", "policy_postprocessor.json"


class LeRobotPolicyError(CheckpointError):
    """A LeRobot policy that `vls eval` cannot run on the suite (or cannot load)."""


@functools.cache
def suite_shapes(suite: str) -> tuple[int, int]:
    """`(state size, action size)` of a suite's environments (its first task's)."""
    from vls.envs.suites import get_suite

    s = get_suite(suite)
    env = s.make_env(sorted(s.tasks)[0], "none")
    try:
        return int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    finally:
        env.close()


class LeRobotNormalizer:
    """The runner's normaliser through LeRobot's own pre/post-processor pipelines."""

    def __init__(self, preprocessor: Any, postprocessor: Any, first_step: int,
                 action_dim: int, robot_state: int, env_state: int) -> None:
        self.preprocessor, self.postprocessor = preprocessor, postprocessor
        self.first_step = first_step
        self.robot_state, self.env_state = robot_state, env_state  # P, E: the split of S
        with torch.no_grad():
            ends = self.postprocessor(torch.tensor([[-1.0] * action_dim, [1.0] * action_dim]))
        self.act_low = tuple(float(v) for v in ends[0])
        self.act_high = tuple(float(v) for v in ends[1])

    def obs(self, states: Tensor) -> Tensor:
        """`[n_obs, S]` states -> LeRobot's normalised state and environment state, `[n_obs, S]`."""
        p = self.robot_state
        batch = {STATE: states[..., :p]}
        if self.env_state:
            batch[ENV] = states[..., p:]
        with torch.no_grad():
            out = self.preprocessor(batch)
        parts = [out[STATE]] + ([out[ENV]] if self.env_state else [])
        return torch.cat(parts, dim=-1).cpu()

    def unact(self, chunk: Tensor) -> Tensor:
        """`[T, A]` normalised chunk -> `[T - first_step, A]` actions from the current step on."""
        with torch.no_grad():
            return self.postprocessor(chunk[..., self.first_step:, :])


@dataclass(frozen=True)
class FromStep:
    """A reward decoding over a chunk whose first `first_step` steps are in the past."""

    space: DeltaEEF
    first_step: int

    @property
    def action_dim(self) -> int:
        return self.space.action_dim

    @property
    def gripper_index(self) -> int:
        return self.space.gripper_index

    @property
    def normalizer(self) -> Any:
        return self.space.normalizer

    def decode(self, chunk: Tensor, position: Tensor) -> Trajectory:
        return self.space.decode(chunk[:, self.first_step:], position)


@dataclass
class LeRobotCheckpoint:
    """What `vls eval` needs of a checkpoint, for a LeRobot DiffusionPolicy (see module doc)."""

    config: TrainConfig
    normalizer: LeRobotNormalizer
    network: LeRobotUnet
    lerobot_policy: Any
    preprocessor: Any
    postprocessor: Any
    path: str
    step: int = 0
    tasks: list[str] = field(default_factory=list)

    def policy(self) -> Any:
        from vls.policies.lerobot import make_view

        return make_view(self.lerobot_policy, eta=self.config.eta)

    def reward_space(self, space: DeltaEEF) -> FromStep:
        return FromStep(space, self.normalizer.first_step)


def _features(cfg: Any, which: str) -> dict[str, tuple[str, tuple[int, ...]]]:
    feats = getattr(cfg, which) or {}
    return {k: (getattr(f.type, "name", str(f.type)), tuple(f.shape)) for k, f in feats.items()}


def check_features(cfg: Any, suite: str) -> None:
    """Raise LeRobotPolicyError unless the policy's features are the suite's state and action."""
    state_dim, action_dim = suite_shapes(suite)
    kind = getattr(cfg, "type", type(cfg).__name__)
    if kind != "diffusion":
        raise LeRobotPolicyError(
            f"vls eval runs state-only LeRobot DiffusionPolicy checkpoints on the {suite} suite; "
            f"this one is {kind!r} (to steer it in your own loop: vls.steering.lerobot.attach)")
    inputs, outputs = _features(cfg, "input_features"), _features(cfg, "output_features")
    extra = {k: v for k, v in inputs.items() if k not in (STATE, ENV)}
    if extra:
        described = ", ".join(f"{k} ({t}, {s})" for k, (t, s) in sorted(extra.items()))
        raise LeRobotPolicyError(
            f"the {suite} suite gives the policy a state vector only ({STATE} and {ENV}); this "
            f"policy also takes {described}")
    if STATE not in inputs:
        raise LeRobotPolicyError(f"the policy has no {STATE} input (inputs: {sorted(inputs)})")
    shapes = {k: v[1] for k, v in inputs.items()}
    if any(len(v) != 1 for v in shapes.values()) or \
            sum(v[0] for v in shapes.values()) != state_dim:
        described = " + ".join(f"{k} {v}" for k, v in sorted(shapes.items()))
        raise LeRobotPolicyError(
            f"the policy's state inputs {described} do not add up to the {suite} suite's state, "
            f"shape ({state_dim},) ({STATE} takes its first numbers, {ENV} the rest)")
    if set(outputs) != {ACTION}:
        raise LeRobotPolicyError(f"the policy must output {ACTION!r} only, it outputs "
                                 f"{sorted(outputs)}")
    if outputs[ACTION][1] != (action_dim,):
        raise LeRobotPolicyError(
            f"the policy's {ACTION} has shape {outputs[ACTION][1]}, the {suite} suite's actions "
            f"have shape ({action_dim},)")


def scheduler_mismatch(lerobot_scheduler: Any, sampler: str, num_train_timesteps: int
                       ) -> list[str]:
    """How LeRobot's scheduler differs from vls's `make_scheduler(sampler, T)` (empty: same)."""
    from vls.policies.diffusion import make_scheduler

    # vls's scheduler with LeRobot's spacing: the steered sampler must step as LeRobot does
    ours = make_scheduler(sampler, num_train_timesteps,
                          timestep_spacing=lerobot_scheduler.config.get("timestep_spacing",
                                                                        "leading"))
    if type(ours) is not type(lerobot_scheduler):
        return [f"type {type(lerobot_scheduler).__name__} (vls: {type(ours).__name__})"]
    out = []
    if not torch.equal(ours.alphas_cumprod, lerobot_scheduler.alphas_cumprod):
        out.append(f"betas ({lerobot_scheduler.config.beta_schedule}, "
                   f"{lerobot_scheduler.config.beta_start}..{lerobot_scheduler.config.beta_end})")
    skip = {"beta_start", "beta_end", "beta_schedule", "trained_betas"}
    for k, v in ours.config.items():
        if k.startswith("_") or k in skip:
            continue
        theirs = lerobot_scheduler.config.get(k)
        if theirs != v:
            out.append(f"{k}={theirs!r} (vls: {v!r})")
    return out


def _import_lerobot() -> None:
    try:
        import vls.policies.lerobot  # noqa: F401 (the version check and import workarounds)
    except ImportError as e:  # LeRobotUnavailable: not a ValueError, which the CLI reports
        raise LeRobotPolicyError(f"--policy {PREFIX}...: {e}") from None


def load_lerobot(path: str, suite: str | None) -> LeRobotCheckpoint:
    """Load a LeRobot policy folder (`save_pretrained` output plus its processors) for `suite`.

    `path` may carry the `lerobot:` prefix. Anything but a local folder is passed to LeRobot's
    `from_pretrained` as a hub id (which downloads it).
    """
    path = str(path).removeprefix(PREFIX)
    if suite is None:
        raise LeRobotPolicyError(f"{PREFIX}{path}: a LeRobot policy is loaded for a suite "
                                 "(its shapes are checked against the suite's)")
    _import_lerobot()
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    local = Path(path).is_dir()
    if local:
        missing = [f for f in ("config.json", "model.safetensors", PRE_FILE, POST_FILE)
                   if not (Path(path) / f).is_file()]
        if missing:
            raise LeRobotPolicyError(
                f"{path}: missing {', '.join(missing)}: not a LeRobot policy folder with its "
                "processors (policy.save_pretrained(dir); preprocessor.save_pretrained(dir); "
                "postprocessor.save_pretrained(dir))")
    try:
        cfg = PreTrainedConfig.from_pretrained(path)
    except Exception as e:
        where = "" if local else " (not a local folder; tried it as a hub id)"
        raise LeRobotPolicyError(f"{path}: cannot read the LeRobot policy config{where}: "
                                 f"{type(e).__name__}: {e}") from None
    check_features(cfg, suite)
    cfg.device = "cpu"
    overrides = {"device_processor": {"device": "cpu"}}
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints while loading
            policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg, strict=True)
            pre, post = make_pre_post_processors(cfg, pretrained_path=path,
                                                 preprocessor_overrides=overrides,
                                                 postprocessor_overrides=overrides)
    except (OSError, RuntimeError, KeyError, ValueError, json.JSONDecodeError) as e:
        raise LeRobotPolicyError(f"{path}: cannot load the LeRobot policy: "
                                 f"{type(e).__name__}: {e}") from None
    policy.eval()
    for p in policy.parameters():
        p.requires_grad_(False)
    model = policy.diffusion
    if cfg.prediction_type != "epsilon":
        raise LeRobotPolicyError(f"only epsilon prediction is supported, this policy predicts "
                                 f"{cfg.prediction_type!r}")
    sampler = cfg.noise_scheduler_type.lower()
    steps, train_steps = int(model.num_inference_steps), int(cfg.num_train_timesteps)
    differs = scheduler_mismatch(model.noise_scheduler, sampler, train_steps)
    if differs:
        raise LeRobotPolicyError(
            f"{path}: vls eval's steered and no-prior samplers use vls's {sampler.upper()} "
            f"scheduler of {train_steps} steps (squaredcos_cap_v2, clipped to [-1, 1]), which must "
            f"be the policy's own; this policy's differs: {'; '.join(differs)}. Steer it in your "
            "own loop with vls.steering.lerobot.attach, which uses its scheduler")
    state_dim, action_dim = suite_shapes(suite)
    try:
        config = TrainConfig(policy="diffusion", horizon=int(cfg.horizon),
                             n_obs=int(cfg.n_obs_steps), n_action_steps=int(cfg.n_action_steps),
                             obs_dim=state_dim, action_dim=action_dim,
                             num_train_timesteps=train_steps, sampler=sampler, num_steps=steps,
                             eta=0.0, timestep_spacing=model.noise_scheduler.config.get(
                                 "timestep_spacing", "leading"))
    except ValueError as e:
        raise LeRobotPolicyError(f"{path}: {e}") from None
    if config.n_action_steps > config.horizon - config.n_obs + 1:
        raise LeRobotPolicyError(f"{path}: n_action_steps {config.n_action_steps} > horizon - "
                                 "n_obs_steps + 1")
    robot = int(cfg.input_features[STATE].shape[0])
    norm = LeRobotNormalizer(pre, post, config.n_obs - 1, action_dim, robot, state_dim - robot)
    from vls.policies.lerobot.diffusion import LeRobotUnet

    return LeRobotCheckpoint(config, norm, LeRobotUnet(model), policy, pre, post, path)
