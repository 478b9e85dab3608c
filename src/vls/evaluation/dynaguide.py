"""The DynaGuide baseline (Du et al., 2025), as its authors run it, on this project's suites.

What DynaGuide does (reference: github.com/MaxDu17/DynaGuide, `core/dynaguide.py`,
`core/embedder_datasets.py`, `core/dynamics_models.py`, `train_dynaguide.py`, the scripts in
`paper_experiments/`), and what is kept here:

- A dynamics model is trained on the play data: from an observation s_t and the action chunk
  a_{t:t+H} that starts there (H = 16, zero-padded past the end of a demonstration) it predicts
  the embedding z_T of the *last* observation of that demonstration (`MultiviewDataset` returns
  `(s, a, s_T)`; `FinalStatePredictionDino` predicts DINO patches of s_T). The chunk is what it
  must read: from one s_t several behaviours of the play data are possible, and the chunk says
  which one is under way. Training mixes in noised chunks (the reference's `--noised`: DDIM
  forward noise at geometric(0.05) levels, in a share of the batch ramped up to one half), since
  the guidance differentiates the model at the sampler's noisy samples.
- Goal embeddings are the embeddings at the last step of each goal demonstration (held-out
  demonstrations of the desired behaviour, the reference's "guidance conditions").
- Guidance: G(a) = logsumexp_j(-||z_j - f(s, a)|| / alpha) over goals j (`torch.cdist`), its
  raw gradient with respect to the *noisy* action a_k (no normalisation), times a scale, in the
  epsilon form eps_hat = eps - sqrt(1 - abar_k) * scale * grad (the reference's
  `_get_action_trajectory_guidance`); stochastic sampling, 4 passes per level, one sample, no
  stages, no adaptive strength, no resampling. The reference's articulated-object runs use
  scale 1-1.5 and alpha 30-40 (`calvin_articulated_object.sh`); defaults here: scale 1.5, alpha 30.
  Negative examples (optional in the reference) are not used.

Departures (features and scale):

- Embedding: the weight-free default replaces DINOv2 patch tokens of a camera image by the scene
  state the simulator reports (`scene_feature_index`: on the tabletop the cubes' xyz and the
  parts' joint fractions, 13 numbers; on LIBERO every object's position and every fixture
  joint, 19 numbers on libero-spatial; on Meta-World the hand's and the two objects' xyz, 9
  numbers), standardised over the play data and multiplied by
  `EMBED_SCALE` = 10. The scale sets
  what alpha means: distances between the outcomes of different behaviours are then a few tens to
  a few hundred units, the regime in which the reference's alpha of 20-40 was chosen (DINO patch
  distances). No DINOv2 weights are reachable from these machines, so no image variant is shipped.
- The dynamics model is an MLP over the standardised state vector (the reference: a transformer
  over DINO patches and proprioception) and the flattened chunk in environment units (the
  reward un-normalises the policy's chunk, a linear map, so the gradient is still taken at the
  noisy action).
- Stochastic sampling is the project's inner MCMC (`vls.steering.mcmc`: re-noise the update back
  to the level and denoise again, M = 4, ITPS's form); the reference's loop repeats the scheduler
  step at the same level without re-noising.

Checkpoint: `model.safetensors` + `config.json` (format "vls-dynamics", version 2: statistics,
goal embeddings per task, the guidance defaults, the suite and the state indices embedded
(`features`; a config without them is the tabletop's), the training recipe, the weights' hash).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from vls.steering import SteeringConfig, steer
from vls.training.runner import PolicyRunner

FORMAT, VERSION = "vls-dynamics", 2
# tabletop STATE_FIELDS: cube xyz (9) and the parts' joint fractions (4)
TABLETOP_FEATURES = (*range(4, 13), *range(25, 29))
# Meta-World's 39-dim observation: hand xyz [0:3], then the task's two objects' positions [4:7]
# and [11:14] (a handle, the button, the puck; zeros where a task has one object)
METAWORLD_FEATURES = (0, 1, 2, *range(4, 7), *range(11, 14))
EMBED_SCALE = 10.0
ALPHA, SCALE, PASSES = 30.0, 1.5, 4  # the reference's articulated-object setting


def scene_feature_index(suite: str, task: str | None = None) -> list[int]:
    """The state indices DynaGuide's weight-free embedding reads: what the scene looks like, not
    the arm. Tabletop: cube xyz and part fractions. LIBERO: each object's position and each
    fixture joint of the task's state layout (`LiberoEnv.state_fields()`; the quaternions are
    left out, as a camera sees a pose mostly through where things are). Meta-World: the objects'
    positions and, unlike the others, the hand's: reach moves nothing but the hand, and the
    camera image the reference embeds shows it."""
    if suite == "tabletop":
        return list(TABLETOP_FEATURES)
    if suite == "metaworld":
        return list(METAWORLD_FEATURES)
    if suite.startswith("libero"):
        from vls.envs.suites import get_suite

        s = get_suite(suite)
        env = s.make_env(task or sorted(s.tasks)[0], "none")
        try:
            slices = env.state_slices()
        finally:
            env.close()
        from vls.envs.libero.env import PROPRIO

        proprio = {name for name, _ in PROPRIO}
        keep = [n for n in slices if n not in proprio and not n.endswith("_quat")]
        return [i for n in keep for i in range(slices[n].start, slices[n].stop)]
    raise ValueError(f"no DynaGuide scene features for the {suite} suite")


def scene_features(state: np.ndarray | Tensor,
                   index: list[int] | tuple[int, ...] = TABLETOP_FEATURES):
    """`[..., F]`: the embedded state entries `index` of states `[..., S]`."""
    return state[..., list(index)]


class DynamicsModel(nn.Module):
    """(standardised state `[B, S]`, chunk `[B, T, A]` in env units) -> predicted embedding of the
    demonstration's last observation `[B, E]`."""

    def __init__(self, obs_dim: int, horizon: int, action_dim: int, embed_dim: int,
                 width: int = 256, dropout: float = 0.0) -> None:
        super().__init__()
        self.obs = nn.Sequential(nn.Linear(obs_dim, width), nn.Mish(), nn.Dropout(dropout))
        self.act = nn.Sequential(nn.Linear(horizon * action_dim, width), nn.Mish())
        self.head = nn.Sequential(nn.Linear(2 * width, width), nn.Mish(), nn.Dropout(dropout),
                                  nn.Linear(width, width), nn.Mish(), nn.Linear(width, embed_dim))

    def forward(self, obs: Tensor, chunk: Tensor) -> Tensor:
        return self.head(torch.cat([self.obs(obs), self.act(chunk.flatten(1))], dim=-1))


@dataclass
class Dynamics:
    model: DynamicsModel
    stats: dict[str, Tensor]  # obs_mean, obs_std, feat_mean, feat_std
    goals: dict[str, Tensor]  # task -> [G, E] embeddings at the last step of goal demonstrations
    meta: dict[str, Any]

    def embed(self, state: Tensor) -> Tensor:
        """z(s) `[..., E]` of states `[..., S]`."""
        f = scene_features(state, self.meta.get("features", TABLETOP_FEATURES))
        return EMBED_SCALE * (f - self.stats["feat_mean"]) / self.stats["feat_std"]

    def predict(self, state: Tensor, chunk: Tensor) -> Tensor:
        """Predicted final embedding `[B, E]` from one state `[S]` and chunks `[B, T, A]`."""
        obs = (state - self.stats["obs_mean"]) / self.stats["obs_std"]
        return self.model(obs.expand(chunk.shape[0], -1), chunk)


def guidance_value(predicted: Tensor, goals: Tensor, alpha: float) -> Tensor:
    """G = logsumexp_j(-||goal_j - predicted|| / alpha) `[B]` (the reference's guidance)."""
    return torch.logsumexp(-torch.cdist(goals, predicted) / alpha, dim=0)


def _windows(episodes, horizon: int):
    """Per step t of every demonstration: s_t, the chunk a_{t:t+H} zero-padded, s_T."""
    x_s, x_a, y = [], [], []
    for states, actions, _ in episodes:
        n = len(actions)
        padded = np.concatenate([actions, np.zeros((horizon, actions.shape[1]), np.float32)])
        for t in range(n):
            x_s.append(states[t])
            x_a.append(padded[t:t + horizon])
            y.append(states[-1])
    return np.array(x_s), np.clip(np.array(x_a), -1, 1), np.array(y)


def train_dynamics(data: str | Path, goals: str | Path, out: str | Path, horizon: int = 16,
                   steps: int = 3000, batch: int = 512, seed: int = 0, noised: bool = True,
                   dropout: float = 0.2, weight_decay: float = 1e-3, progress: bool = True,
                   suite: str = "tabletop", features: list[int] | None = None) -> dict:
    """Train on the play data in `data`; goal embeddings from the demonstrations in `goals`;
    the embedding reads `features` (default: `scene_feature_index(suite)`)."""
    from tqdm import tqdm

    from vls.policies.diffusion import make_scheduler
    from vls.training.data import read_episodes

    episodes = read_episodes(data)
    features = list(scene_feature_index(suite, episodes[0][2]) if features is None
                    else features)
    s, a, last = (torch.tensor(v, dtype=torch.float32) for v in _windows(episodes, horizon))
    feats = scene_features(s, features)
    stats = {"obs_mean": s.mean(0), "obs_std": s.std(0).clamp_min(0.01),
             "feat_mean": feats.mean(0), "feat_std": feats.std(0).clamp_min(0.02)}
    model_stats = Dynamics(None, stats, {}, {"features": features})  # type: ignore[arg-type]
    z_last = model_stats.embed(last)
    sn = (s - stats["obs_mean"]) / stats["obs_std"]
    goal_eps = read_episodes(goals)
    goal_z: dict[str, list] = {}
    for states, _, task in goal_eps:
        goal_z.setdefault(task, []).append(model_stats.embed(torch.tensor(states[-1])))
    abar = make_scheduler("ddim", 100).alphas_cumprod
    torch.manual_seed(seed)
    model = DynamicsModel(s.shape[1], horizon, a.shape[-1], z_last.shape[1], dropout=dropout)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    g = torch.Generator().manual_seed(seed)
    # held-out demonstrations (10 %) for the validation loss, so windows of one episode do not
    # straddle the split
    ep_of = torch.tensor(np.concatenate([np.full(len(e[1]), i) for i, e in enumerate(episodes)]))
    val_eps = torch.randperm(len(episodes), generator=g)[: max(1, len(episodes) // 10)]
    is_val = torch.isin(ep_of, val_eps)
    val, tr = is_val.nonzero().flatten(), (~is_val).nonzero().flatten()
    geo = torch.distributions.Geometric(torch.tensor(0.05))
    first = None
    for step in tqdm(range(steps), desc="dynamics", disable=not progress):
        i = tr[torch.randint(0, len(tr), (batch,), generator=g)]
        chunk = a[i].clone()
        if noised:  # the reference's --noised augmentation
            k = geo.sample((batch,)).clamp(0, 99).long()
            ab = abar[k][:, None, None]
            noisy = ab.sqrt() * chunk + (1 - ab).sqrt() * torch.randn(chunk.shape, generator=g)
            mask = torch.rand(batch, generator=g) < min(0.5, step / steps)
            chunk[mask] = noisy[mask]
        loss = torch.mean((model(sn[i], chunk) - z_last[i]) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        first = float(loss.detach()) if first is None else first
    model.eval()
    with torch.no_grad():
        val_loss = float(torch.mean((model(sn[val], a[val]) - z_last[val]) ** 2))
        train_loss = float(torch.mean((model(sn[tr[:20000]], a[tr[:20000]])
                                       - z_last[tr[:20000]]) ** 2))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    weights = {f"model.{k}": v for k, v in model.state_dict().items()}
    weights |= {f"stats.{k}": v for k, v in stats.items()}
    weights |= {f"goal.{k}": torch.stack(v) for k, v in goal_z.items()}
    save_file(weights, str(out / "model.safetensors"))
    counts: dict[str, int] = {}
    for _, _, task in episodes:
        counts[task] = counts.get(task, 0) + 1
    meta = {"format": FORMAT, "version": VERSION, "obs_dim": int(s.shape[1]),
            "horizon": horizon, "action_dim": int(a.shape[-1]), "embed_dim": int(z_last.shape[1]),
            "suite": suite, "features": features, "embed_scale": EMBED_SCALE, "alpha": ALPHA,
            "scale": SCALE, "passes": PASSES,
            "steps": steps, "batch": batch, "seed": seed, "noised": noised,
            "dropout": dropout, "weight_decay": weight_decay,
            "play_demos": counts, "goal_demos": {k: len(v) for k, v in goal_z.items()},
            "first_loss": first, "train_loss": train_loss, "val_loss": val_loss,
            "tasks": sorted(goal_z), "weights_sha256": hashlib.sha256(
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
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint of version {VERSION}")
    if hashlib.sha256(raw).hexdigest() != meta.get("weights_sha256"):
        raise CheckpointError(f"{path}/model.safetensors does not match its hash")
    w = load_file(str(path / "model.safetensors"))
    model = DynamicsModel(meta["obs_dim"], meta["horizon"], meta["action_dim"], meta["embed_dim"])
    model.load_state_dict({k[6:]: v for k, v in w.items() if k.startswith("model.")})
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return Dynamics(model, {k[6:]: v for k, v in w.items() if k.startswith("stats.")},
                    {k[5:]: v for k, v in w.items() if k.startswith("goal.")}, meta)


class DynaGuideObjective:
    """The guidance function for one task: `reward(state)` -> `G(chunk [B, T, A] policy units)
    -> [B]`, the logsumexp goal similarity of the predicted final embedding (<= log G)."""

    def __init__(self, dynamics: Dynamics, task: str, space: Any, alpha: float | None = None
                 ) -> None:
        if task not in dynamics.goals:
            raise ValueError(f"the dynamics model has no goal examples for {task!r}; it has "
                             f"{sorted(dynamics.goals)}")
        self.dynamics, self.goals, self.space = dynamics, dynamics.goals[task], space
        self.alpha = float(dynamics.meta.get("alpha", ALPHA) if alpha is None else alpha)

    def reward(self, state: np.ndarray | Tensor):
        s = torch.as_tensor(state, dtype=torch.float32)

        def g(chunk: Tensor) -> Tensor:
            env_chunk = self.space.normalizer.unnormalize(chunk)  # linear: grad at a_k survives
            return guidance_value(self.dynamics.predict(s, env_chunk), self.goals, self.alpha)

        return g


def dynaguide_steering(scale: float = SCALE, passes: int = PASSES) -> SteeringConfig:
    """One sample, raw gradient at the noisy action times `scale`, `passes` per level."""
    return SteeringConfig(particles=1, guidance_scale=scale, gradient_target="noisy",
                          grad_norm="none", mcmc_steps=passes, repulsion_scale=0.0, fk=False)


class GuidedRunner(PolicyRunner):
    """A `PolicyRunner` whose chunks come from `sample(runner, condition) -> (chunk, row)`, with
    the current state at hand (`self.state`); the rows are kept in `trace`. The baselines' runner:
    no stages, no triggers, no adaptive strength."""

    def __init__(self, ckpt: Any, seed: int, sample: Any) -> None:
        super().__init__(ckpt, seed)
        self._sample, self.trace = sample, []
        self.state: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.trace = []

    def act(self, state: np.ndarray) -> np.ndarray:
        self.state = np.asarray(state, dtype=np.float32)
        return super().act(state)

    def sample_chunk(self, condition: Tensor) -> Tensor:
        chunk, row = self._sample(self, condition)
        self.trace.append({"chunk": len(self.trace), **row})
        return chunk


def dynaguide_runner(ckpt: Any, dynamics: Dynamics, task: str, space: Any, seed: int,
                     scale: float | None = None, alpha: float | None = None) -> GuidedRunner:
    objective = DynaGuideObjective(dynamics, task, space, alpha)
    config = dynaguide_steering(float(dynamics.meta.get("scale", SCALE) if scale is None
                                      else scale), int(dynamics.meta.get("passes", PASSES)))

    def sample(runner: GuidedRunner, condition: Tensor):
        result = steer(runner.policy, condition, objective.reward(runner.state), config,
                       runner.generator)
        value = float(result.rewards[0])
        return result.chunk, {"guidance": value, "goal_distance": -objective.alpha * value
                              if math.isfinite(value) else value,
                              "grad_rms": float(np.mean([t.grad_rms for t in result.trace]))}

    return GuidedRunner(ckpt, seed, sample)


def sanity_check(dynamics: Dynamics, ckpt: Any, demos: str | Path, tasks: list[str] | None = None,
                 every: int = 16, samples: int = 8, alpha: float | None = None,
                 seed: int = 0, until: int | None = None) -> dict[str, Any]:
    """Does the guidance signal point the right way? On held-out demonstrations, at every
    `every`-th step t of each (t < `until` if given): G(expert chunk a_{t:t+H}) against G of
    `samples` chunks of the base policy at the same observation, and the cosine between dG/da
    at each base sample and (expert chunk - sample), in the policy's normalised units. Returns
    per-task and overall `win` (share of (t, sample) pairs where the expert scores higher),
    `margin` (mean G(expert) - G(sample)) and `cosine` (mean)."""
    from vls.evaluation.episode import action_space
    from vls.training.data import read_episodes

    suite = dynamics.meta.get("suite", "tabletop")
    space = action_space(suite, ckpt)
    policy = ckpt.policy()
    runner = PolicyRunner(ckpt)  # for a language-conditioned policy: the task's instruction
    scale = torch.tensor(space.normalizer.scale)
    offset = torch.tensor(space.normalizer.offset)
    gen = torch.Generator().manual_seed(seed)
    rows: dict[str, dict[str, list]] = {}
    for states, actions, task in read_episodes(demos):
        if tasks is not None and task not in tasks:
            continue
        objective = DynaGuideObjective(dynamics, task, space, alpha)
        lang = None
        if ckpt.config.language:  # the demonstrations' own (unperturbed) instruction
            from vls.envs.suites import get_suite
            runner.set_instruction(get_suite(suite).tasks[task].instructions[0])
            lang = runner.language
        n, h = len(actions), ckpt.config.horizon
        padded = np.concatenate([actions, np.zeros((h, actions.shape[1]), np.float32)])
        row = rows.setdefault(task, {"win": [], "margin": [], "cosine": []})
        for t in range(0, min(n - h // 2, until or n), every):
            hist = torch.tensor(np.stack([states[max(t - k, 0)] for k in
                                          range(ckpt.config.n_obs - 1, -1, -1)]))
            cond = ckpt.normalizer.obs(hist).flatten()[None]
            if lang is not None:
                cond = torch.cat([cond, lang], dim=1)
            base = policy.sample(cond, samples, gen)  # [S, T, A] normalised
            expert = ((torch.tensor(np.clip(padded[t:t + h], -1, 1)) - offset) / scale)[None]
            g = objective.reward(states[t])
            x = torch.cat([expert, base]).requires_grad_(True)
            value = g(x)
            (grad,) = torch.autograd.grad(value.sum(), x)
            value = value.detach()
            row["win"] += (value[0] > value[1:]).float().tolist()
            row["margin"] += (value[0] - value[1:]).tolist()
            d = (expert - base.detach()).flatten(1)
            row["cosine"] += torch.nn.functional.cosine_similarity(
                grad[1:].flatten(1), d, dim=1).tolist()
    out: dict[str, Any] = {"tasks": {}}
    for task, row in rows.items():
        out["tasks"][task] = {k: float(np.mean(v)) for k, v in row.items()}
    for k in ("win", "margin", "cosine"):
        out[k] = float(np.mean([v[k] for v in out["tasks"].values()]))
    return out
