"""A DynaGuide-style baseline: guidance towards goal examples through a learned dynamics model.

DynaGuide (Du et al., 2025) trains a dynamics model on play data that predicts the embedding of a
future observation from the current one and an action chunk, and guides a frozen diffusion policy
with the gradient of a kernel similarity between that prediction and embeddings of goal
observations. This version keeps the structure and changes the representation:

- features are object state read from the simulator (cube xyz, the parts' joint fractions: 13
  numbers on the tabletop) instead of DINOv2 patch embeddings of camera images;
- the dynamics model is an MLP: (features and hand position at the chunk's start, the chunk in
  env units) -> the change of the features over the chunk (16 actions);
- goal examples are the feature changes, start to end, of the task's successful demonstrations;
  R(chunk) = mean_j exp(-||(f_t - f_0 + delta_hat - g_j) / scale||^2 / 2) in [0, 1], with f_0
  the episode's first features, so a chunk scores by how far it takes the scene towards a goal.
Guidance: gradient on x0_hat, fixed strength, no FK, no repulsion, no inner MCMC, one objective
for the whole episode (no stages), as in DynaGuide.

Checkpoint: `model.safetensors` + `config.json` (feature statistics, goal examples per task,
weights hash), trained by `train_dynamics` on the same demonstrations as the play policy.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from vls.rewards.program import Stage

FORMAT = "vls-dynamics"
CUBE_POS, PART_STATE, TCP = slice(4, 13), slice(25, 29), slice(0, 3)  # tabletop STATE_FIELDS


def features(state: np.ndarray | Tensor):
    """`[..., 13]`: cube xyz (9) and part fractions (4) of tabletop states `[..., 41]`."""
    if isinstance(state, Tensor):
        return torch.cat([state[..., CUBE_POS], state[..., PART_STATE]], dim=-1)
    return np.concatenate([state[..., CUBE_POS], state[..., PART_STATE]], axis=-1)


class DynamicsModel(nn.Module):
    def __init__(self, horizon: int, action_dim: int, n_feat: int = 13, width: int = 256
                 ) -> None:
        super().__init__()
        self.horizon, self.action_dim, self.n_feat = horizon, action_dim, n_feat
        self.net = nn.Sequential(nn.Linear(n_feat + 3 + horizon * action_dim, width), nn.Mish(),
                                 nn.Linear(width, width), nn.Mish(), nn.Linear(width, n_feat))

    def forward(self, feat: Tensor, tcp: Tensor, chunk: Tensor) -> Tensor:
        """feat `[B, F]` and tcp `[B, 3]` standardised, chunk `[B, T, A]` env units -> the
        standardised change of the features over the chunk `[B, F]`."""
        return self.net(torch.cat([feat, tcp, chunk.flatten(1)], dim=-1))


@dataclass
class Dynamics:
    model: DynamicsModel
    stats: dict[str, Tensor]  # feat_mean, feat_std, tcp_mean, tcp_std, delta_std, goal_scale
    goals: dict[str, Tensor]  # task -> [G, F] feature changes of its demonstrations

    def predict(self, state: Tensor, chunk: Tensor) -> Tensor:
        """Predicted features after the chunk `[B, F]` from a state `[41]`, chunks `[B, T, A]`."""
        s = self.stats
        f = (features(state) - s["feat_mean"]) / s["feat_std"]
        tcp = (state[TCP] - s["tcp_mean"]) / s["tcp_std"]
        b = chunk.shape[0]
        delta = self.model(f.expand(b, -1), tcp.expand(b, -1), chunk) * s["delta_std"]
        return features(state) + delta


def _windows(episodes, horizon):
    x_f, x_t, x_a, y = [], [], [], []
    for states, actions, _ in episodes:
        n = len(actions)
        for t in range(0, n - 1):
            idx = np.clip(np.arange(t, t + horizon), 0, n - 1)
            end = min(t + horizon, n - 1)
            x_f.append(features(states[t]))
            x_t.append(states[t, TCP])
            x_a.append(actions[idx])
            y.append(features(states[end]) - features(states[t]))
    return (np.array(x_f), np.array(x_t), np.clip(np.array(x_a), -1, 1), np.array(y))


def train_dynamics(data: str | Path, out: str | Path, horizon: int = 16, steps: int = 4000,
                   batch: int = 512, seed: int = 0, progress: bool = True) -> dict:
    from tqdm import tqdm

    from vls.training.data import read_episodes

    episodes = read_episodes(data)
    f, tcp, a, y = (torch.tensor(v, dtype=torch.float32) for v in _windows(episodes, horizon))
    stats = {"feat_mean": f.mean(0), "feat_std": f.std(0).clamp_min(0.01),
             "tcp_mean": tcp.mean(0), "tcp_std": tcp.std(0).clamp_min(0.01),
             "delta_std": y.std(0).clamp_min(1e-3)}
    goals: dict[str, list] = {}
    for states, _, task in episodes:
        goals.setdefault(task, []).append(features(states[-1]) - features(states[0]))
    all_goals = np.concatenate([np.stack(g) for g in goals.values()])
    stats["goal_scale"] = torch.tensor(all_goals.std(0), dtype=torch.float32).clamp_min(0.01)
    torch.manual_seed(seed)
    model = DynamicsModel(horizon, a.shape[-1])
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-5)
    g = torch.Generator().manual_seed(seed)
    fn = (f - stats["feat_mean"]) / stats["feat_std"]
    tn = (tcp - stats["tcp_mean"]) / stats["tcp_std"]
    yn = y / stats["delta_std"]
    n_val = len(f) // 10
    perm = torch.randperm(len(f), generator=g)
    val, tr = perm[:n_val], perm[n_val:]
    first = None
    for _ in tqdm(range(steps), desc="dynamics", disable=not progress):
        i = tr[torch.randint(0, len(tr), (batch,), generator=g)]
        loss = torch.mean((model(fn[i], tn[i], a[i]) - yn[i]) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = float(loss.detach()) if first is None else first
    with torch.no_grad():
        val_loss = float(torch.mean((model(fn[val], tn[val], a[val]) - yn[val]) ** 2))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    weights = {f"model.{k}": v for k, v in model.state_dict().items()}
    weights |= {f"stats.{k}": v for k, v in stats.items()}
    weights |= {f"goal.{k}": torch.tensor(np.stack(v), dtype=torch.float32)
                for k, v in goals.items()}
    save_file(weights, str(out / "model.safetensors"))
    meta = {"format": FORMAT, "horizon": horizon, "action_dim": int(a.shape[-1]),
            "steps": steps, "seed": seed, "first_loss": first, "val_loss": val_loss,
            "tasks": sorted(goals), "weights_sha256": hashlib.sha256(
                (out / "model.safetensors").read_bytes()).hexdigest()}
    (out / "config.json").write_text(json.dumps(meta, indent=2))
    return meta


def load_dynamics(path: str | Path) -> Dynamics:
    from vls.training.checkpoint import CheckpointError, resolve

    path = resolve(path)
    try:
        meta = json.loads((path / "config.json").read_text())
        raw = (path / "model.safetensors").read_bytes()
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path}: not a dynamics checkpoint ({e})") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint")
    if hashlib.sha256(raw).hexdigest() != meta.get("weights_sha256"):
        raise CheckpointError(f"{path}/model.safetensors does not match its hash")
    w = load_file(str(path / "model.safetensors"))
    model = DynamicsModel(meta["horizon"], meta["action_dim"])
    model.load_state_dict({k[6:]: v for k, v in w.items() if k.startswith("model.")})
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return Dynamics(model, {k[6:]: v for k, v in w.items() if k.startswith("stats.")},
                    {k[5:]: v for k, v in w.items() if k.startswith("goal.")})


class DynaGuideObjective:
    """Stands in for a one-stage reward program in the controller: the goal-similarity reward
    of the predicted outcome. `state()` returns the current state `[41]`."""

    def __init__(self, dynamics: Dynamics, task: str, state, start_state: np.ndarray) -> None:
        if task not in dynamics.goals:
            raise ValueError(f"the dynamics model has no goal examples for {task!r}; it has "
                             f"{sorted(dynamics.goals)}")
        self.dynamics, self.goals, self.state = dynamics, dynamics.goals[task], state
        self.f0 = features(torch.tensor(start_state, dtype=torch.float32))
        self.task = f"dynaguide: {task}"
        self.stages = [Stage("goal similarity", "", advance=1.0, reinforce=0.0)]

    def stage_reward(self, s: int, space, position: Tensor, keypoints: Tensor | None = None):
        state = torch.tensor(self.state(), dtype=torch.float32)
        scale = self.dynamics.stats["goal_scale"]

        def reward(chunk: Tensor) -> Tensor:
            env_chunk = space.normalizer.unnormalize(chunk).clamp(-1, 1)
            change = self.dynamics.predict(state, env_chunk) - self.f0  # [B, F]
            d2 = (((change[:, None] - self.goals[None]) / scale) ** 2).sum(-1)  # [B, G]
            return torch.exp(-0.5 * d2).mean(dim=1)

        return reward
