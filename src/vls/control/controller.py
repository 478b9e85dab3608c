"""The closed-loop VLS controller: per action chunk, steer the frozen policy with the current
stage's reward, then adapt the strength and switch stages from the feedback.

Per chunk t (the policy's receding horizon: `n_action_steps` of each chunk are executed):
  1. events from the actions just executed: the gripper closed for `grasp_settle` steps next to
     a keypoint, the stage's own where one is near (CLOSED, and that keypoint is now "held"),
     releasing it (OPENED), the held keypoint leaving the hand (DROPPED); each goes to the
     stage manager.
  2. keypoints now (tracking), the stage's reward `R_s(chunk)` decoded from the hand's position.
  3. `steer(policy, condition, R_s, steering, lambda_t)` -> B particles -> the chosen chunk, its
     reward R_t (the final denoising step's, as in the paper).
  4. feedback: lambda_{t+1} = lambda_max * sigmoid(1 - R_t / R_base) (adaptive.py); the trigger
     (Schmitt, or the memoryless ablation) on R_t -> ADVANCE / REINFORCE / STALL -> manager.
A reward program that raises at run time is logged; the controller switches to the fallback
program (the offline compiler's) where it has one, else samples this chunk unsteered and tells the
manager (REWARD_FAILED), and the episode goes on.

Steered sampling uses the checkpoint's network with the sampler's noise set to `steer_eta`
(DDIM eta / flow noise injection), since FK resampling needs a stochastic sampler; the frozen
weights are untouched.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from vls.control.adaptive import AdaptiveStrength
from vls.control.keypoints import KeypointSource
from vls.control.stages import Decision, OfflineStageManager, StageContext, StageManager
from vls.control.triggers import Event, SchmittTrigger, ThresholdTrigger
from vls.rewards.decoding import ActionSpace
from vls.rewards.program import RewardProgram
from vls.steering import RewardError, SteeringConfig, steer
from vls.training.checkpoint import Checkpoint, build_policy
from vls.training.runner import PolicyRunner


@dataclass(frozen=True)
class ControllerConfig:
    lambda_max: float = 20.0  # the first chunk of a stage uses lambda_max / 2 (unit-RMS gradients)
    # lambda_max's multiple in a stage that ends with no gripper event (a lift, carry, pull or
    # turn: the hand moves what it holds); grasps and releases keep lambda_max. 1: one ceiling
    move_gain: float = 1.0
    adaptive: bool = True  # False: lambda fixed at lambda_max / 2 (vls-no-adaptive)
    schmitt: bool = True  # False: memoryless thresholds (vls-no-schmitt)
    retry_gain: float = 1.5  # a "retry" multiplies lambda_max by this ...
    max_boost: float = 4.0  # ... up to this factor
    patience: int = 6  # chunks low and not improving -> STALL
    # the least rise of the stage's reward over its best that counts as improving (0: any);
    # a reward creeping up by less in `patience` chunks is a STALL, and guidance strengthens
    min_progress: float = 0.0
    steer_eta: float = 0.5  # sampler noise for steered sampling (FK needs a stochastic sampler)
    grasp_distance: float = 0.04  # m: a close counts as a grasp of a keypoint this near the hand
    grasp_settle: int = 8  # steps the close must be held before it counts (the fingers' travel)
    drop_distance: float = 0.08  # m: the held keypoint this far from the hand -> DROPPED
    max_queries: int = 16  # stage-manager queries per episode before the offline rules take over
    base_floor: float = 0.15  # floor of R_base in the adaptive schedule (adaptive.py)
    # The gripper's own signal, where the state has the finger joints (LIBERO's Panda: state
    # indices 7, 8, metres): `finger_gap` = the two indices whose difference is the opening, or
    # one index that is the opening itself (Meta-World's state[3]: the fingers' distance apart
    # over 0.1 m, clipped to [0, 1]; `hold_gap` is then in the same units).
    # A close held `grasp_settle` steps with the fingers stopped more than `hold_gap` apart is
    # a grasp (an empty hand shuts to ~2 mm; a bowl's rim holds them ~2 cm apart), of the
    # keypoint within `grasp_distance` (`_grasp_target`); the fingers then shutting while
    # still closed is a drop. None: the hand-keypoint distance alone decides (the suites
    # without finger joints in their state).
    finger_gap: tuple[int, ...] | None = None
    hold_gap: float = 0.008  # m
    # The other signal a robot has of what it holds: the tracked keypoint moving with the hand.
    # While the hand moved at least `follow_m` since the last chunk and the held keypoint moved
    # with it (within half that), the object is held whatever the fingers say (a thin rim can
    # let them shut below hold_gap), so the fingers alone do not make a drop.
    follow_m: float = 0.01  # m
    # Score only a chunk's first `reward_steps` actions: those executed before the next chunk
    # is planned (its n_action_steps). None: the whole chunk (the paper's). A reward on the
    # chunk's end lets the executed half dawdle while every replanned chunk ends on target.
    reward_steps: int | None = None

    def __post_init__(self) -> None:
        for k in ("lambda_max", "move_gain", "retry_gain", "max_boost", "grasp_distance",
                  "drop_distance", "base_floor", "hold_gap", "follow_m", "min_progress"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be a finite number >= 0, got {v!r}")
        if self.min_progress >= 1.0:
            raise ValueError(f"min_progress must be below 1, got {self.min_progress!r}")
        if not 0.0 <= self.steer_eta <= 1.0:
            raise ValueError("steer_eta must be in [0, 1]")
        if self.reward_steps is not None and (not isinstance(self.reward_steps, int)
                                              or self.reward_steps < 1):
            raise ValueError(f"reward_steps must be None or an int >= 1, got {self.reward_steps!r}")
        if self.patience < 1 or self.max_queries < 0 or self.grasp_settle < 1:
            raise ValueError("patience and grasp_settle must be >= 1 and max_queries >= 0")
        if self.finger_gap is not None and (len(self.finger_gap) not in (1, 2) or not all(
                isinstance(i, int) and i >= 0 for i in self.finger_gap)):
            raise ValueError("finger_gap must be one or two state indices")


class VLSController(PolicyRunner):
    """A `PolicyRunner` whose chunks come from the guided sampler under a stage program."""

    def __init__(self, ckpt: Checkpoint, steering: SteeringConfig, space: ActionSpace,
                 config: ControllerConfig | None = None, manager: StageManager | None = None,
                 seed: int = 0, prior: Any = None,
                 tcp_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """`tcp_offset`: the tool centre (what rewards and keypoints refer to) relative to the
        state's first three numbers (the hand position both suites report), metres."""
        super().__init__(ckpt, seed)
        self.tcp_offset = torch.tensor(tcp_offset, dtype=torch.float32)
        self.steering, self.space = steering, space
        self.config = config or ControllerConfig()
        self.manager = manager or OfflineStageManager()
        self.offline = OfflineStageManager()
        # the sampler that is steered: the same frozen network (or an unlearned `prior`, the
        # no-prior control), with sampling noise for FK
        self.steer_policy = prior if prior is not None else build_policy(
            ckpt.config.replace(eta=self.config.steer_eta), ckpt.network)
        self.program: RewardProgram | None = None

    # -- episode -------------------------------------------------------------------------------
    def begin(self, program: RewardProgram, keypoints: KeypointSource,
              fallback: RewardProgram | None = None, seed: int | None = None) -> None:
        """Start an episode under `program` (call after env.reset and keypoints.table())."""
        self.reset(seed)
        self.program, self.fallback, self.source = program, fallback, keypoints
        self.stage, self.chunk_index, self.queries = 0, 0, 0
        self.state: np.ndarray | None = None
        self.executed: list[np.ndarray] = []
        self.grip_closed, self.held = False, None
        self._last_seen: tuple[Tensor, Tensor] | None = None  # (keypoints, hand) at the last chunk
        self.closed_steps, self.close_pending = 0, False  # the current close, not yet judged
        self.closes_judged = 0  # closes held grasp_settle steps and judged (grasp or not)
        self.strength = AdaptiveStrength(self.config.lambda_max, self.config.adaptive,
                                         self.config.base_floor)
        self.strength.new_stage(self._stage_scale())
        self.trigger = self._trigger()
        self.trace: list[dict] = []
        self.decisions: list[dict] = []
        self.failures: list[str] = []

    def _stage_scale(self) -> float:
        """The current stage's multiple of lambda_max (`ControllerConfig.move_gain`)."""
        moves = self.program.stages[self.stage].gripper is None
        return self.config.move_gain if moves else 1.0

    def _trigger(self) -> SchmittTrigger | ThresholdTrigger:
        st = self.program.stages[self.stage]
        kind = SchmittTrigger if self.config.schmitt else ThresholdTrigger
        return kind(st.advance, st.reinforce, self.config.patience, self.config.min_progress)

    def act(self, state: np.ndarray) -> np.ndarray:
        if self.program is None:
            raise RuntimeError("call begin(program, keypoints) before act()")
        self.state = np.asarray(state, dtype=np.float32)
        action = super().act(state)
        self.executed.append(np.asarray(action))
        return action

    # -- one chunk -----------------------------------------------------------------------------
    def sample_chunk(self, condition: Tensor) -> Tensor:
        t0 = time.perf_counter()
        kp = self.source.positions()
        hand = torch.tensor(self.state[:3], dtype=torch.float32) + self.tcp_offset  # tcp [3] m
        events = self._execution_events(kp, hand)
        self.executed = []
        for ev in events:
            self._apply(ev, float("nan"))
        row: dict[str, Any] = {"chunk": self.chunk_index, "stage": self.stage,
                               "stage_name": self.program.stages[self.stage].name,
                               "events": [e.value for e in events]}
        # the preset's guidance_scale multiplies lambda_t: 1 for vls, 0 for no-grad / base
        lam = self.strength.current * self.steering.guidance_scale
        try:
            result = steer(self.steer_policy, condition,
                           self.program.stage_reward(self.stage, self.space, hand, kp,
                                                   self.config.reward_steps),
                           self.steering, self.generator, guidance_scale=lam)
        except RewardError as e:
            chunk, reward = self._reward_failed(str(e), condition, hand, kp, lam)
            row.update(particle=None, reward_failed=str(e))
        else:
            chunk, reward = result.chunk, float(result.rewards[result.index])
            row.update(particle=result.index, reward_mean=float(result.rewards.mean()),
                       denoiser_calls=result.denoiser_calls)
        row.update(reward=reward, **{"lambda": lam})
        if math.isfinite(reward):
            self.strength.update(reward)
            ev = self.trigger.update(reward)
            if ev is not None:
                row["events"].append(ev.value)
                self._apply(ev, reward)
        row.update(next_stage=self.stage, next_lambda=self.strength.current,
                   ms=1000.0 * (time.perf_counter() - t0))
        self.trace.append(row)
        self.chunk_index += 1
        return chunk

    def _reward_failed(self, message: str, condition: Tensor, hand: Tensor, kp: Tensor,
                       lam: float) -> tuple[Tensor, float]:
        self.failures.append(f"chunk {self.chunk_index}, stage {self.stage}: {message}")
        if self.fallback is not None and self.program is not self.fallback:
            self.program = self.fallback
            self.stage = min(self.stage, len(self.program.stages) - 1)
            self.trigger = self._trigger()
            try:
                result = steer(self.steer_policy, condition,
                               self.program.stage_reward(self.stage, self.space, hand, kp,
                                                   self.config.reward_steps),
                               self.steering, self.generator, guidance_scale=lam)
                return result.chunk, float(result.rewards[result.index])
            except RewardError as e:
                self.failures.append(f"fallback program failed too: {e}")
        self._apply(Event.REWARD_FAILED, float("nan"))
        return self.policy.sample(condition, 1, self.generator)[0], float("nan")

    def _execution_events(self, kp: Tensor, hand: Tensor) -> list[Event]:
        events = []
        dist = torch.linalg.vector_norm(kp - hand, dim=-1)  # [K] metres
        for a in self.executed:
            closed = bool(a[-1] > 0)  # last action dim: gripper, +1 close (both suites)
            if closed and not self.grip_closed:
                self.closed_steps, self.close_pending = 0, True
            elif not closed and self.grip_closed:
                self.close_pending = False
                if self.held is not None:
                    self.held = None  # a release of what was grasped
                    events.append(Event.OPENED)
            self.closed_steps += closed
            self.grip_closed = closed
        # a close is judged once the fingers have had `grasp_settle` steps to shut: lifting at
        # once pulls the object out of half-closed fingers
        holding = self._fingers_blocked()
        if self.close_pending and self.closed_steps >= self.config.grasp_settle:
            self.close_pending = False
            self.closes_judged += 1
            near = self._grasp_target(dist)
            if near is not None and holding is not False:
                self.held = near
                events.append(Event.CLOSED)
        if self.held is not None and (float(dist[self.held]) > self.config.drop_distance
                                      or (holding is False and self.grip_closed
                                          and not self._follows(kp, hand))):
            self.held = None
            events.append(Event.DROPPED)
        self._last_seen = (kp.clone(), hand.clone())
        return events

    def _grasp_target(self, dist: Tensor) -> int | None:
        """The keypoint a settled close grasps: the nearest of those the stage's reward reads,
        if one is within `grasp_distance`, else the nearest of all; None: none that near.
        Nearest of all alone held the stove's rim point beside the bowl the hand held by its
        rim, and saw the bowl dropped as it rose (LIBERO spatial dev seed 1020)."""
        reads = [i for i in self.program.stages[self.stage].keypoints_read() if i < len(dist)]
        for pool in (reads, range(len(dist))):
            if len(pool):
                i = min(pool, key=lambda j: float(dist[j]))
                if float(dist[i]) <= self.config.grasp_distance:
                    return int(i)
        return None

    def _follows(self, kp: Tensor, hand: Tensor) -> bool:
        """Whether the held keypoint moved with the hand since the last chunk (the hand having
        moved at least `follow_m`)."""
        if self._last_seen is None or self.held is None:
            return False
        last_kp, last_hand = self._last_seen
        moved = hand - last_hand
        step = float(torch.linalg.vector_norm(moved))
        if step < self.config.follow_m:
            return False
        lag = float(torch.linalg.vector_norm((kp[self.held] - last_kp[self.held]) - moved))
        return lag < 0.5 * step

    def _fingers_blocked(self) -> bool | None:
        """Whether the fingers stand apart (something between them), from the state's finger
        joints; None where the config names none."""
        gap = self.config.finger_gap
        if gap is None or self.state is None:
            return None
        opening = (float(self.state[gap[0]]) if len(gap) == 1
                   else abs(float(self.state[gap[0]] - self.state[gap[1]])))
        return opening > self.config.hold_gap

    def _apply(self, event: Event, reward: float) -> None:
        ctx = StageContext(self.program, self.stage, self.chunk_index, reward, self.decisions)
        manager = self.manager
        if manager.name != "offline":
            if self.queries >= self.config.max_queries:
                manager = self.offline
            else:
                self.queries += 1
        decision: Decision = manager.decide(event, ctx)
        self.decisions.append({"chunk": self.chunk_index, "stage": self.stage,
                             "event": event.value, "decision": asdict(decision),
                             "manager": manager.name})
        if decision.action == "retry":
            self.strength.strengthen(self.config.retry_gain, self.config.max_boost)
        elif decision.action in ("advance", "goto"):
            nxt = self.stage + 1 if decision.action == "advance" else decision.stage
            if nxt is None or not 0 <= nxt < len(self.program.stages):
                return  # a manager's out-of-range answer is ignored (logged above)
            self.stage = nxt
            self.strength.new_stage(self._stage_scale())
            self.trigger = self._trigger()

    def summary(self) -> dict[str, Any]:
        return {"stages_reached": max([r["next_stage"] for r in self.trace], default=0),
                "final_stage": self.stage, "chunks": len(self.trace),
                "reward_failures": len(self.failures),
                "reward_failure_reasons": [f[:300] for f in self.failures[:5]],
                "manager_queries": self.queries,
                "chunk_ms_median": float(np.median([r["ms"] for r in self.trace]))
                if self.trace else None}
