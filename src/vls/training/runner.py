"""Running a trained base policy in an environment: observation history, action queue, rollouts.

`PolicyRunner.act(state)` keeps the last `n_obs` states, and when its queue of actions is empty
samples a new chunk (`sample_chunk`, the hook the steering controller replaces), unnormalises it
and queues its first `n_action_steps` actions (receding horizon, as diffusion policy executes).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch

from vls.training.checkpoint import Checkpoint


class PolicyRunner:
    def __init__(self, ckpt: Checkpoint, seed: int = 0) -> None:
        self.ckpt, self.cfg, self.norm = ckpt, ckpt.config, ckpt.normalizer
        self.policy = ckpt.policy()
        self.generator = torch.Generator().manual_seed(seed)
        self.instruction: str | None = None
        self._language: torch.Tensor | None = None  # [1, E] the instruction's embedding
        self.reset()

    @property
    def language(self) -> torch.Tensor | None:
        """`[1, E]` the normalised embedding of the instruction set (None before one is set or
        for a policy without language)."""
        return self._language

    def set_instruction(self, text: str) -> None:
        """The instruction a language-conditioned policy reads (ignored by the others)."""
        self.instruction = text
        if self.cfg.language:
            from vls.policies.language import get_encoder

            if not isinstance(text, str) or not text.strip():
                raise ValueError("this policy is language-conditioned: it needs the task's "
                                 f"instruction, got {text!r}")

            emb = get_encoder(self.cfg.language).embed([text])
            if emb.shape[1] != self.cfg.language_dim:
                raise ValueError(f"the encoder {self.cfg.language} gives {emb.shape[1]}-d "
                                 f"embeddings; this policy was trained on {self.cfg.language_dim}")
            self._language = self.norm.lang(torch.from_numpy(emb))

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.generator.manual_seed(seed)
        self.history: deque[np.ndarray] = deque(maxlen=self.cfg.n_obs)
        self.queue: list[np.ndarray] = []

    def condition(self) -> torch.Tensor:
        hist = list(self.history)
        hist = [hist[0]] * (self.cfg.n_obs - len(hist)) + hist
        obs = torch.tensor(np.stack(hist), dtype=torch.float32)
        cond = self.norm.obs(obs).flatten()[None]  # [1, n_obs * S]
        if self.cfg.language:
            if self._language is None:
                raise ValueError("this policy is language-conditioned: give it the task's "
                                 "instruction (set_instruction) before the first action")
            cond = torch.cat([cond, self._language], dim=1)  # [1, n_obs * S + E]
        return cond

    def sample_chunk(self, condition: torch.Tensor) -> torch.Tensor:
        """One normalised chunk `[T, A]` from the frozen policy (unsteered)."""
        return self.policy.sample(condition, 1, self.generator)[0]

    def act(self, state: np.ndarray) -> np.ndarray:
        state = np.asarray(state, dtype=np.float32)
        if state.shape != (self.cfg.obs_dim,):
            raise ValueError(f"state must have {self.cfg.obs_dim} values, got {state.shape}")
        self.history.append(state)
        if not self.queue:
            chunk = self.norm.unact(self.sample_chunk(self.condition()))
            self.queue = list(chunk[: self.cfg.n_action_steps].numpy())
        return self.queue.pop(0)


def completion_checker(env: Any) -> Any:
    """`check(success) -> set of task names completed so far in this episode`. On the tabletop
    every task's own check is watched (from those not already satisfied at reset), so a play
    policy's modes show; elsewhere the env's task, from its success flag."""
    from vls.envs.tabletop.env import TabletopEnv

    if isinstance(env, TabletopEnv):
        from vls.envs.tabletop.tasks import TASKS, success

        pending = {n for n, t in TASKS.items()
                   if not success(t, env.model, env.data, env.start_cubes)}
        done: set[str] = set()

        def check(_: bool) -> set[str]:
            for n in list(pending):
                if success(TASKS[n], env.model, env.data, env.start_cubes):
                    pending.discard(n)
                    done.add(n)
            return done

        return check
    seen: set[str] = set()

    def check_one(success: bool) -> set[str]:
        if success:
            seen.add(env.task.name)
        return seen

    return check_one


def rollout(make_env: Any, tasks: list[str], ckpt: Checkpoint, episodes: int, seed: int,
            progress: bool = False) -> dict[str, Any]:
    """`{"tasks": {NAME: {"episodes", "success", "completed": {TASK: count}, "any": n}}}`, `any`
    the episodes that completed at least one task (the play policy's measure)."""
    from tqdm import tqdm

    runner = PolicyRunner(ckpt, seed)
    out: dict[str, Any] = {"tasks": {}}
    bar = tqdm(total=len(tasks) * episodes, desc="rollout", unit="episode", disable=not progress)
    for name in tasks:
        env = make_env(name)
        row = {"episodes": episodes, "success": 0, "completed": {}, "any": 0}
        for i in range(episodes):
            obs, info = env.reset(seed=seed + i)
            runner.reset(seed + i)
            runner.set_instruction(info.get("instruction") or env.task.instructions[0])
            check = completion_checker(env)
            success = False
            for _ in range(env.max_steps):
                obs, _, success, truncated, _ = env.step(runner.act(obs))
                completed = check(success)
                if success or truncated:
                    break
            row["success"] += int(bool(success))
            row["any"] += int(bool(completed))
            for t in completed:
                row["completed"][t] = row["completed"].get(t, 0) + 1
            bar.update(1)
        out["tasks"][name] = row
    bar.close()
    return out
