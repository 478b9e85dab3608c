"""One evaluation episode: (suite, task, ood, seed, method) -> a JSON-able record.

The record (one line of `episodes.jsonl`):
  {"method", "suite", "task", "group", "ood", "seed", "instruction", "success", "steps",
   "completed": [tasks the episode completed], "chunk_ms": [per-chunk inference ms],
   "reward_synthesis_calls", "stages": number of program stages, "stage_reached",
   "reward_failures", "reward_failure_reasons" (the first five, when a reward failed at run time
   and the fallback program or the unsteered policy took over the chunk), "program_error" (null
   or why the instruction did not compile),
   "trace": per-chunk controller rows (steered methods; only with trace=True)}
With a model (`vlm` other than "offline") the record also has "vlm" (the spec),
"reward_synthesis_repairs", "reward_synthesis_fallback" (null, or which program took over and
why), "stage_decision_calls" and "stage_decision_fallbacks"; "reward_synthesis_calls" then
counts model requests (first + repairs; a cache or replay hit counts), with "offline" it is 1
(the compiler). Offline records are unchanged.
Keypoints come from the simulator state (`StateKeypoints`) or, with `keypoints="grounding"`,
from the RGB-D views (`GroundedKeypoints`: grounded at the start, tracked every chunk; the
record then has "keypoints": "grounding" and "grounding_ms", per-chunk grounding time; `vls
eval`'s default where the suite has grounding cameras); reward programs from the
offline compiler or the model (`vls.vlm`). Every steered record says where its keypoints came
from: "keypoint_source" "oracle" (simulator state; DynaGuide's scene-state embedding too) or
"grounding". An instruction that yields no program is recorded
(`program_error`) and the episode is run unsteered, so results are never silently lost.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import torch

from vls.control import VLSController
from vls.envs.suites import get_suite
from vls.evaluation.grounding import keypoint_source
from vls.evaluation.methods import for_suite, get_method, reads_keypoints, unlearned_prior
from vls.grounding.camera import GroundingError
from vls.rewards.compiler import CompileError, compile_instruction
from vls.rewards.decoding import DeltaEEF, Normalizer
from vls.rewards.program import RewardProgram, compile_program
from vls.rewards.sandbox import RewardProgramError
from vls.training import checkpoint
from vls.training.runner import PolicyRunner, completion_checker


@dataclass(frozen=True)
class EpisodeSpec:
    suite: str
    task: str
    ood: str
    seed: int
    method: str
    policy: str  # checkpoint name or path, or lerobot:PATH (lerobot_policy.py)
    instruction: str | None = None  # overrides the layout's instruction
    max_steps: int | None = None  # shorter episodes than the suite's limit (smoke tests)
    vlm: str = "offline"  # --vlm spec: who writes the programs and decides stages
    vlm_cache: str | None = None  # folder of recorded model requests (not part of the key)
    keypoints: str = "state"  # --keypoints: the simulator's scene points, or "grounding" (RGB-D)

    def key(self) -> tuple:
        return (self.method, self.task, self.ood, self.seed, self.instruction or "",
                self.policy, self.max_steps or 0, self.vlm,
                self.keypoints if reads_keypoints(self.method) else "state")


def action_space(suite_name: str, ckpt: checkpoint.Checkpoint) -> DeltaEEF:
    """How the policy's normalised chunks move the hand in this suite (for reward decoding)."""
    suite = get_suite(suite_name)
    norm = ckpt.normalizer
    space = DeltaEEF(step_m=suite.step_m, gain=suite.eef_gain, bounds=suite.workspace,
                     action_dim=ckpt.config.action_dim, gripper_index=ckpt.config.action_dim - 1,
                     normalizer=Normalizer.from_min_max(norm.act_low, norm.act_high))
    # a LeRobot DiffusionPolicy's chunk starts n_obs_steps - 1 steps back (lerobot_policy.py)
    return ckpt.reward_space(space) if hasattr(ckpt, "reward_space") else space


def target_program(program: RewardProgram, horizon: int) -> RewardProgram:
    """ITPS's single objective: the path ends at the first keypoint the program refers to."""
    import re

    ids = [int(i) for s in program.stages for i in re.findall(r"kp\[(\d+)\]", s.source)]
    target = ids[0] if ids else 0
    data = program.to_dict()
    data["stages"] = [{"name": "reach target", "advance": 1.0, "reinforce": 0.0,
                       "gripper": None, "source": "def reward(traj, kp):\n"
                       f"    return reach(traj, kp[{target}], scale=0.05)\n"}]
    return compile_program(data, horizon)


VLM_CAMERA = {"tabletop": "front", "metaworld": "corner2"}


def vlm_image(env: Any, cams: Any, camera: str, source: Any) -> bytes:
    """The image the VLM sees (synthesis and stage decisions): the suite's `camera` now with the
    keypoints numbered on it as in the table (grounding's annotated image), PNG."""
    from vls.evaluation.grounding import drawn_image
    from vls.vlm.images import png_bytes

    return png_bytes(drawn_image(env, cams, camera, source))


def _vlm_reasoning(spec: EpisodeSpec, method: Any, env: Any, source: Any, table: list,
                   instruction: str, horizon: int, record: dict[str, Any]) -> tuple:
    """`(program, fallback program, stage manager, cameras)` from the model in `spec.vlm`;
    the synthesis log goes into `record`. Raises RewardProgramError when no program results."""
    from vls.vlm import SynthesisError, VLMStageManager, make_backend, synthesize_program

    backend = make_backend(spec.vlm, cache_dir=spec.vlm_cache)
    camera = VLM_CAMERA[spec.suite]
    frame = get_suite(spec.suite).compiler_frame()
    cams = env.cameras((camera,))
    try:
        program, log = synthesize_program(instruction, table, backend,
                                          vlm_image(env, cams, camera, source), horizon,
                                          particles=method.steering.particles, frame=frame)
    except BaseException as e:
        cams.close()
        if isinstance(e, SynthesisError):
            record.update(reward_synthesis_calls=e.log.calls,
                          reward_synthesis_repairs=e.log.repairs,
                          reward_synthesis_fallback=e.log.fallback)
        raise
    record.update(reward_synthesis_calls=log.calls, reward_synthesis_repairs=log.repairs,
                  reward_synthesis_fallback=log.fallback)
    try:  # the offline program takes over if the model's raises at run time
        fallback = compile_instruction(instruction, table, horizon, **frame)
    except RewardProgramError:
        fallback = None
    manager = (VLMStageManager(backend, image=lambda: vlm_image(env, cams, camera, source))
               if method.program == "stages" else None)
    return program, fallback, manager, cams


_CACHE: dict[str, checkpoint.Checkpoint] = {}
DYNAMICS = "{suite}-dynamics"  # the bundled dynamics model of a suite (DynaGuide baseline)


def _load(policy: str, suite: str | None = None) -> checkpoint.Checkpoint:
    """A vls checkpoint by name or path, or `lerobot:PATH` (checked against `suite`)."""
    if policy.startswith("lerobot:"):
        from vls.evaluation.lerobot_policy import load_lerobot

        key = f"{policy}@{suite}"
        if key not in _CACHE:
            _CACHE[key] = load_lerobot(policy, suite)
        return _CACHE[key]
    if policy not in _CACHE:
        _CACHE[policy] = checkpoint.load(policy)
    return _CACHE[policy]


@dataclass
class _Steering:
    """What an episode steers with, once the reasoning step has run: a program (and the
    fallback and stage manager a VLM brings) over a keypoint source, or a baseline's own runner;
    neither when the method is unsteered or no program resulted. `cams`: renderers to close."""

    program: RewardProgram | None = None
    fallback: RewardProgram | None = None
    manager: Any = None
    source: Any = None
    baseline: PolicyRunner | None = None
    cams: tuple = ()


def _new_record(spec: EpisodeSpec, suite: Any, instruction: str) -> dict[str, Any]:
    record: dict[str, Any] = {
        "method": spec.method, "suite": spec.suite, "task": spec.task,
        "group": suite.tasks[spec.task].group, "ood": spec.ood, "seed": spec.seed,
        "instruction": instruction, "requested": spec.instruction, "policy": spec.policy,
        "max_steps": spec.max_steps, "reward_synthesis_calls": 0,
        "program_error": None, "stages": 0}
    if spec.vlm != "offline":
        record["vlm"] = spec.vlm
    return record


def _dynaguide(spec: EpisodeSpec, ckpt: Any, record: dict[str, Any]) -> _Steering:
    from vls.evaluation.dynaguide import dynaguide_runner, load_dynamics

    name = DYNAMICS.format(suite=spec.suite)
    if not (checkpoint.BUNDLED / name / "config.json").is_file():
        raise ValueError(f"dynaguide needs a dynamics model of the {spec.suite} suite (bundled "
                         f"as {name}: benchmarks/train_bundled.sh trains the tabletop's and "
                         "Meta-World's, benchmarks/train_libero.sh the LIBERO suites')")
    record["keypoint_source"] = "oracle"  # its embedding is the simulator's scene state
    return _Steering(baseline=dynaguide_runner(ckpt, load_dynamics(name), spec.task,
                                               action_space(spec.suite, ckpt), spec.seed))


def _reasoning(spec: EpisodeSpec, method: Any, env: Any, ckpt: Any, instruction: str,
               record: dict[str, Any]) -> _Steering:
    """Keypoints, then the program (the compiler's or the model's), then a baseline's runner
    where the method has one. A program that cannot be had is recorded (`program_error`) and
    the episode runs unsteered."""
    if method.program == "dynaguide":
        return _dynaguide(spec, ckpt, record)
    if not method.steered:
        return _Steering()
    # all grounded keypoints, as a model reads them off the image: the compiler, too, takes a
    # tall object's grasp height from its surface points (`scene.Scene.grasp_raise`)
    kinds = ("centre", "surface")
    source, kp_cams = keypoint_source(env, spec.suite, spec.keypoints, kinds)
    # the protocol's label: exact simulator keypoints are an oracle, RGB-D grounding is not
    record["keypoint_source"] = "oracle" if spec.keypoints == "state" else "grounding"
    if spec.keypoints != "state":
        record["keypoints"] = spec.keypoints
    out = _Steering(source=source, cams=(kp_cams,))
    horizon = ckpt.config.horizon
    try:
        table = source.table()
        if spec.vlm == "offline":
            record["reward_synthesis_calls"] += 1
            out.program = compile_instruction(instruction, table, horizon,
                                              **get_suite(spec.suite).compiler_frame())
        else:
            out.program, out.fallback, out.manager, vlm_cams = _vlm_reasoning(
                spec, method, env, source, table, instruction, horizon, record)
            out.cams += (vlm_cams,)
        if method.program == "itps":  # the user's target point (itps.py)
            from vls.evaluation.itps import itps_runner, user_target

            out.baseline = itps_runner(ckpt, action_space(spec.suite, ckpt), source,
                                       user_target(out.program), spec.seed,
                                       batch=method.particles,
                                       tcp_offset=get_suite(spec.suite).tcp_offset)
        if method.program == "target":
            out.program = target_program(out.program, horizon)
    except (CompileError, RewardProgramError, GroundingError) as e:
        record["program_error"] = str(e)
        out.program = out.baseline = None
    return out


def _runner(spec: EpisodeSpec, method: Any, ckpt: Any, steering: _Steering,
            record: dict[str, Any]) -> PolicyRunner:
    """The baseline's runner, the VLS controller over the program, or the frozen policy."""
    if steering.baseline is not None:
        runner = steering.baseline
        runner.reset(spec.seed)
        record["stages"] = 1
        return runner
    if steering.program is None:
        runner = PolicyRunner(ckpt, spec.seed)
        runner.reset(spec.seed)
        return runner
    prior = unlearned_prior(ckpt, method.controller.steer_eta) if method.prior else None
    controller = VLSController(ckpt, method.steering, action_space(spec.suite, ckpt),
                               method.controller, manager=steering.manager, seed=spec.seed,
                               prior=prior, tcp_offset=get_suite(spec.suite).tcp_offset)
    controller.begin(steering.program, steering.source, fallback=steering.fallback,
                     seed=spec.seed)
    record["stages"] = len(steering.program.stages)
    return controller


def _rollout(spec: EpisodeSpec, env: Any, obs: Any, runner: PolicyRunner,
             frames: list | None, cams: Any, camera: str | None) -> dict[str, Any]:
    """Step the env with the runner's actions until success, truncation or the step limit."""
    check = completion_checker(env)
    chunk_ms, success, steps, completed = [], False, 0, set()
    for _ in range(spec.max_steps or env.max_steps):
        steps += 1
        fresh = not runner.queue
        t0 = time.perf_counter()
        action = runner.act(obs)
        if fresh:
            chunk_ms.append(1000.0 * (time.perf_counter() - t0))
        obs, _, success, truncated, _ = env.step(action)
        completed = check(success)
        if cams is not None:
            view = cams.render(env.data, depth=False, segmentation=False)[camera]
            frames.append((view.rgb, _overlay(runner, success)))
        if success or truncated or steps == spec.max_steps:
            break
    return {"success": bool(success), "steps": steps, "completed": sorted(completed),
            "chunk_ms": [round(v, 2) for v in chunk_ms]}


def _summary(spec: EpisodeSpec, runner: PolicyRunner, steering: _Steering, trace: bool
             ) -> dict[str, Any]:
    """What the controller (or a baseline's runner) reports about the episode."""
    out: dict[str, Any] = {}
    if isinstance(runner, VLSController):
        s = runner.summary()
        out.update(stage_reached=s["stages_reached"], reward_failures=s["reward_failures"])
        if s["reward_failures"]:  # why a reward failed at run time (the episode went on)
            out["reward_failure_reasons"] = s["reward_failure_reasons"]
        if spec.keypoints != "state":
            out["grounding_ms"] = [round(v, 2) for v in steering.source.ms]
        if steering.manager is not None:
            out.update(stage_decision_calls=steering.manager.calls,
                       stage_decision_fallbacks=steering.manager.fallbacks)
    if trace and (isinstance(runner, VLSController) or steering.baseline is not None):
        out["trace"] = runner.trace
    return out


def run_episode(spec: EpisodeSpec, trace: bool = False, frames: list | None = None,
                camera: str | None = None) -> dict[str, Any]:
    """Run one episode. `frames`, if given, receives `(rgb image, overlay text)` per step."""
    suite = get_suite(spec.suite)
    if spec.task not in suite.tasks:
        raise ValueError(f"unknown {spec.suite} task {spec.task!r}")
    method = for_suite(get_method(spec.method), spec.suite)
    ckpt = _load(spec.policy, spec.suite)
    env = suite.make_env(spec.task, spec.ood)
    obs, info = env.reset(seed=spec.seed)
    instruction = spec.instruction or info["instruction"]
    torch.manual_seed(spec.seed)
    record = _new_record(spec, suite, instruction)
    steering, cams = _Steering(), None
    try:
        steering = _reasoning(spec, method, env, ckpt, instruction, record)
        runner = _runner(spec, method, ckpt, steering, record)
        runner.set_instruction(instruction)  # what a language-conditioned policy reads
        cams = env.cameras((camera,)) if frames is not None and camera else None
        record.update(_rollout(spec, env, obs, runner, frames, cams, camera))
    finally:
        for c in (cams, *steering.cams):
            if c is not None:
                c.close()
        env.close()
    record.update(_summary(spec, runner, steering, trace))
    return record


def _overlay(runner: PolicyRunner, success: bool) -> str:
    if isinstance(runner, VLSController) and runner.trace:
        row = runner.trace[-1]
        name = runner.program.stages[runner.stage].name
        text = f"stage {runner.stage + 1}/{len(runner.program.stages)} {name}  " \
               f"R={row['reward']:.2f}  lambda={row['lambda']:.2f}"
    else:
        text = "unsteered"
    return text + ("  SUCCESS" if success else "")
