"""How far LIBERO's hand moves per unit of action: the `eef_gain` of the suite registry.

OSC_POSE re-bases its target on the current pose every step and the arm covers only part of
the commanded 5 cm per unit in one 20 Hz step, so reward decoding (p[t+1] = p[t] + gain * 0.05 *
a[t, :3]) needs the fitted gain, not 1. Fitted by least squares (`vls.rewards.decoding.fit_gain`)
on the scripted experts' first steps, which are what demonstrations hold.
"""

from __future__ import annotations

import numpy as np

from vls.envs.libero.env import LiberoEnv

STEP_M = 0.05  # OSC_POSE: metres of commanded motion per unit of a[:3]
# (suite, LIBERO task index): bowls, a bottle, and the knob (a sweep at low speed)
FIT_TASKS = (("libero-spatial", 0), ("libero-object", 2), ("libero-goal", 8), ("libero-goal", 7))


def expert_motion(suite: str, task: str, seeds: tuple[int, ...], steps: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Actions `[N, steps, 7]` and grip-site positions `[N, steps + 1, 3]` of expert episodes."""
    env = LiberoEnv(suite, task)
    try:
        acts, poss = [], []
        for seed in seeds:
            obs, _ = env.reset(seed=seed)
            policy = env.expert(seed=seed)
            a, p = [], [env.hand_pos.copy()]
            for _ in range(steps):
                a.append(policy.get_action(obs))
                obs, *_ = env.step(a[-1])
                p.append(env.hand_pos.copy())
            acts.append(a)
            poss.append(p)
        return np.array(acts), np.array(poss)
    finally:
        env.close()


def fit_eef_gain(tasks: tuple[tuple[str, int], ...] = FIT_TASKS, seeds: tuple[int, ...] = (0, 1, 2),
                 steps: int = 60) -> dict:
    """`{"gain", "per_episode", "r2", "episodes", "steps"}` over the tasks' expert episodes."""
    import torch

    from vls.envs.libero.tasks import suite_tasks
    from vls.rewards.decoding import fit_gain

    parts = [expert_motion(s, list(suite_tasks(s))[i], seeds, steps) for s, i in tasks]
    a = torch.tensor(np.concatenate([x for x, _ in parts]))
    p = torch.tensor(np.concatenate([y for _, y in parts]))
    gain = fit_gain(a, p, STEP_M)
    moved = p[:, 1:] - p[:, :-1]
    resid = moved - gain * STEP_M * a[..., :3].clamp(-1, 1)
    r2 = 1.0 - float((resid ** 2).sum() / ((moved - moved.mean()) ** 2).sum())
    return {"gain": gain, "per_episode": [fit_gain(a[i:i + 1], p[i:i + 1], STEP_M)
                                          for i in range(len(a))],
            "r2": r2, "episodes": len(a), "steps": steps}
