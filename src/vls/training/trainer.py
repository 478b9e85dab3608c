"""Training a base policy on demonstrations: epsilon-prediction diffusion or pi0-style flow.

Losses (per batch of normalised action chunks a `[B, T, A]`, condition c = flattened normalised
observation history):
  diffusion  k ~ U{0..K-1}, eps ~ N(0, I), x_k = sqrt(abar_k) a + sqrt(1 - abar_k) eps,
             L = ||eps_theta(x_k, k, c) - eps||^2                      (DDPM)
  flow       t ~ U(0, 1), noise ~ N(0, I), x_t = t noise + (1 - t) a,
             L = ||v_theta(x_t, t, c) - (noise - a)||^2               (pi0 / LeRobot convention)
The saved network is an exponential moving average of the trained weights (diffusers' `EMAModel`
with warm-up, as Diffusion Policy trains), unless `ema_power` is 0; validation uses it too.
Checkpoints every `save_every` steps (and at the end) to `out/`; a run finding a checkpoint and
`train_state.pt` in `out/` resumes from them (raw weights, EMA, optimizer, schedule, generator).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from diffusers.training_utils import EMAModel
from tqdm import tqdm

from vls.policies.diffusion import make_scheduler
from vls.training import checkpoint
from vls.training.config import TrainConfig
from vls.training.data import Normalizer, read_episodes, windows


def loss_fn(cfg: TrainConfig, net: torch.nn.Module, a: torch.Tensor, c: torch.Tensor,
            g: torch.Generator, abar: torch.Tensor | None) -> torch.Tensor:
    noise = torch.randn(a.shape, generator=g)
    if cfg.policy == "diffusion":
        k = torch.randint(0, cfg.num_train_timesteps, (a.shape[0],), generator=g)
        ab = abar[k][:, None, None]
        x = ab.sqrt() * a + (1 - ab).sqrt() * noise
        return torch.mean((net(x, k.float(), c) - noise) ** 2)
    t = torch.rand(a.shape[0], generator=g)
    x = t[:, None, None] * noise + (1 - t[:, None, None]) * a
    return torch.mean((net(x, t, c) - (noise - a)) ** 2)


def prepare(cfg: TrainConfig, data: str | Path) -> tuple[TrainConfig, Normalizer, dict, list]:
    episodes = read_episodes(data)
    rng = np.random.default_rng(cfg.seed)
    order = rng.permutation(len(episodes))
    n_val = round(cfg.val_fraction * len(episodes)) if len(episodes) > 1 else 0
    val_eps = [episodes[i] for i in order[:n_val]]
    train_eps = [episodes[i] for i in order[n_val:]]
    obs_dim, act_dim = train_eps[0][0].shape[1], train_eps[0][1].shape[1]
    encoder = None
    if cfg.language:
        from vls.policies.language import get_encoder

        encoder = get_encoder(cfg.language)
        if not all(e.instruction for e in episodes):
            raise ValueError("a language-conditioned policy needs each demonstration's "
                             "instruction; these files have demonstrations without one")
    cfg = cfg.replace(obs_dim=int(obs_dim), action_dim=int(act_dim),
                      language_dim=encoder.dim if encoder else 0)
    norm = Normalizer.fit(np.concatenate([e[0] for e in train_eps]),
                          np.concatenate([e[1] for e in train_eps]), cfg.obs_std_floor)
    if encoder is not None:
        norm = norm.fit_language(encoder.embed(sorted({e.instruction for e in train_eps})))
    split = {}
    for name, eps in (("train", train_eps), ("val", val_eps)):
        if not eps:
            continue
        o, a = windows(eps, cfg.n_obs, cfg.horizon)
        o = norm.obs(torch.from_numpy(o)).flatten(1)  # [W, n_obs * S]
        if encoder is not None:  # each window's instruction embedding: [W, E] after the state
            per_ep = encoder.embed([e.instruction for e in eps])
            lang = np.repeat(per_ep, [len(e[1]) for e in eps], axis=0)
            o = torch.cat([o, norm.lang(torch.from_numpy(lang))], dim=1)
        split[name] = (o, norm.act(torch.from_numpy(a)))  # [W, T, A]
    tasks = sorted({e[2] for e in episodes})
    return cfg, norm, split, tasks


def train(cfg: TrainConfig, data: str | Path, out: str | Path, progress: bool = True
          ) -> dict[str, Any]:
    """Train (or resume) and save to `out`; returns `{"step", "train_loss", "val_loss", ...}`."""
    out = Path(out)
    cfg, norm, split, tasks = prepare(cfg, data)
    torch.manual_seed(cfg.seed)
    net = checkpoint.build_network(cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, cfg.steps) / cfg.steps)))
    g = torch.Generator().manual_seed(cfg.seed)
    ema = EMAModel(net.parameters(), decay=cfg.ema_max_decay, use_ema_warmup=True,
                   power=cfg.ema_power) if cfg.ema_power > 0 else None
    start, history = 0, []
    state_file = out / "train_state.pt"
    if state_file.exists() and (out / "config.json").exists():
        ck = checkpoint.load(out)
        if ck.config.replace(steps=cfg.steps) != cfg.replace(steps=cfg.steps):
            raise ValueError(f"{out} holds a run with another config; choose another --out")
        state = torch.load(state_file, weights_only=False)
        net.load_state_dict(state.get("network", ck.network.state_dict()))
        for p in net.parameters():
            p.requires_grad_(True)
        if ema is not None:
            ema.load_state_dict(state["ema"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        g.set_state(state["generator"])
        start, history = state["step"], state["history"]
    abar = make_scheduler("ddpm", cfg.num_train_timesteps).alphas_cumprod.float() \
        if cfg.policy == "diffusion" else None
    obs, act = split["train"]
    net.train()
    bar = tqdm(range(start, cfg.steps), initial=start, total=cfg.steps, desc="train",
               disable=not progress)
    loss_ema = None
    for step in bar:
        idx = torch.randint(0, len(obs), (min(cfg.batch_size, len(obs)),), generator=g)
        loss = loss_fn(cfg, net, act[idx], obs[idx], g, abar)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        if ema is not None:
            ema.step(net.parameters())
        value = float(loss.detach())
        loss_ema = value if loss_ema is None else 0.98 * loss_ema + 0.02 * value
        done = step + 1
        if done % cfg.val_every == 0 or done == cfg.steps:
            with _averaged(net, ema):
                val = validate(cfg, net, split, abar)
            row = {"step": done, "train_loss": loss_ema, "val_loss": val}
            history.append(row)
            bar.set_postfix(loss=f"{loss_ema:.4f}", val=f"{row['val_loss']}")
        if done % cfg.save_every == 0 or done == cfg.steps:
            _save(out, cfg, norm, net, ema, done, tasks, opt, sched, g, history)
    net.eval()
    summary = {"step": cfg.steps, "history": history, "tasks": tasks, "out": str(out),
               "train_windows": len(obs), "parameters": sum(p.numel() for p in net.parameters())}
    (out / "train_log.json").write_text(json.dumps(summary, indent=2))
    return summary


@torch.no_grad()
def validate(cfg: TrainConfig, net: torch.nn.Module, split: dict, abar: torch.Tensor | None
             ) -> float | None:
    if "val" not in split:
        return None
    was = net.training
    net.eval()
    g = torch.Generator().manual_seed(12345)  # the same noise every time: comparable numbers
    obs, act = split["val"]
    losses = [float(loss_fn(cfg, net, act[i:i + 512], obs[i:i + 512], g, abar))
              for i in range(0, len(obs), 512)]
    net.train(was)
    return float(np.mean(losses))


class _averaged:
    """Within the block `net` holds the EMA weights; the trained weights come back after it."""

    def __init__(self, net: torch.nn.Module, ema: EMAModel | None) -> None:
        self.net, self.ema = net, ema

    def __enter__(self) -> None:
        if self.ema is not None:
            self.ema.store(self.net.parameters())
            self.ema.copy_to(self.net.parameters())

    def __exit__(self, *exc: object) -> None:
        if self.ema is not None:
            self.ema.restore(self.net.parameters())


def _save(out: Path, cfg: TrainConfig, norm: Normalizer, net: torch.nn.Module,
          ema: EMAModel | None, step: int, tasks: list[str], opt: Any, sched: Any,
          g: torch.Generator, history: list) -> None:
    raw = {k: v.detach().clone() for k, v in net.state_dict().items()}
    with _averaged(net, ema):
        checkpoint.save(out, cfg, norm, net, step, tasks)
    torch.save({"network": raw, "ema": ema.state_dict() if ema is not None else None,
                "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                "generator": g.get_state(), "step": step, "history": history},
               out / "train_state.pt.tmp")
    (out / "train_state.pt.tmp").replace(out / "train_state.pt")
