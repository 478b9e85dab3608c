"""Small denoiser networks of the project's own: a 1-D temporal convolutional U-Net with FiLM.

In the style of Chi et al.'s diffusion policy (`ConditionalUnet1D`): the action chunk `[B, T, D]`
is convolved along time T with D as channels; each residual block is modulated (FiLM: scale and
bias per channel) by an embedding of the denoising time and the observation condition.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import torch
from torch import Tensor, nn


def sinusoidal_embedding(time: Tensor, dim: int, max_period: float = 10_000.0) -> Tensor:
    """`[B]` -> `[B, dim]` transformer-style embedding of a (possibly fractional) time."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / half)
    args = time.float()[:, None] * freqs[None, :]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)


class FiLMResBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish, FiLM-modulated by the embedding, twice, with a residual."""

    def __init__(self, c_in: int, c_out: int, emb_dim: int, kernel: int = 5, groups: int = 8):
        super().__init__()
        pad = kernel // 2
        self.conv1 = nn.Sequential(nn.Conv1d(c_in, c_out, kernel, padding=pad),
                                   nn.GroupNorm(groups, c_out), nn.Mish())
        self.conv2 = nn.Sequential(nn.Conv1d(c_out, c_out, kernel, padding=pad),
                                   nn.GroupNorm(groups, c_out), nn.Mish())
        self.film = nn.Sequential(nn.Mish(), nn.Linear(emb_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor, emb: Tensor) -> Tensor:  # x [B, C, T], emb [B, E]
        h = self.conv1(x)
        scale, bias = self.film(emb).unsqueeze(-1).chunk(2, dim=1)
        h = self.conv2(h * (1.0 + scale) + bias)
        return h + self.skip(x)


class TemporalConvDenoiser(nn.Module):
    """A 1-D temporal U-Net denoiser: `forward(x [B,T,D], time [B], cond [B,C]) -> [B,T,D]`.

    `time` is the scheduler's integer timestep (diffusion) or flow time t in [0, 1]; it is
    multiplied by `time_scale` before the sinusoidal embedding (use 1000 for flow times).
    `cond_dim = 0` makes the network unconditional (`encode` returns None). `obs_hidden` widths
    put an MLP (Linear, Mish, ..., Linear) on the condition before FiLM; empty: the condition goes
    to FiLM as it is, as in Chi et al.'s low-dimensional policies (one Mish + Linear per block,
    too weak to find which object is near the gripper among many).
    `encode(observation [C] | [1, C]) -> [1, C]`: the identity on a state vector, for now; image
    encoders plug in here.
    """

    def __init__(self, action_dim: int, cond_dim: int = 0, channels: tuple[int, ...] = (64, 128),
                 emb_dim: int = 64, time_scale: float = 1.0, kernel: int = 5,
                 obs_hidden: tuple[int, ...] = ()) -> None:
        super().__init__()
        self.action_dim, self.cond_dim, self.time_scale = action_dim, cond_dim, time_scale
        self.emb_dim = emb_dim
        self.time_mlp = nn.Sequential(nn.Linear(emb_dim, 2 * emb_dim), nn.Mish(),
                                      nn.Linear(2 * emb_dim, emb_dim))
        self.obs_mlp: nn.Module = nn.Identity()
        if cond_dim and obs_hidden:
            layers: list[nn.Module] = []
            for a, b in itertools.pairwise((cond_dim, *obs_hidden)):
                layers += [nn.Linear(a, b), nn.Mish()]
            self.obs_mlp = nn.Sequential(*layers[:-1])  # no activation after the last layer
        film_dim = emb_dim + (obs_hidden[-1] if cond_dim and obs_hidden else cond_dim)
        widths = [action_dim, *channels]
        self.down = nn.ModuleList(FiLMResBlock(a, b, film_dim, kernel)
                                  for a, b in itertools.pairwise(widths))
        self.mid = FiLMResBlock(channels[-1], channels[-1], film_dim, kernel)
        self.up = nn.ModuleList(FiLMResBlock(2 * hi, lo, film_dim, kernel)
                                for hi, lo in itertools.pairwise(channels[::-1]))
        self.out = nn.Conv1d(channels[0], action_dim, 1)

    def encode(self, observation: Any) -> Tensor | None:
        if self.cond_dim == 0:
            return None
        obs = torch.as_tensor(observation, dtype=torch.float32)
        obs = obs.unsqueeze(0) if obs.dim() == 1 else obs
        if obs.shape[-1] != self.cond_dim:
            raise ValueError(f"observation must have {self.cond_dim} features, got {obs.shape[-1]}")
        return obs

    def forward(self, x: Tensor, time: Tensor, condition: Tensor | None = None) -> Tensor:
        emb = self.time_mlp(sinusoidal_embedding(time * self.time_scale, self.emb_dim))
        if self.cond_dim:
            if condition is None:
                raise ValueError("this network is conditional: pass the encoded observation")
            emb = torch.cat([emb, self.obs_mlp(condition.to(emb.dtype))], dim=-1)
        h = x.transpose(1, 2)  # [B, D, T]
        skips = []
        for block in self.down:
            h = block(h, emb)
            skips.append(h)
        h = self.mid(h, emb)
        for block in self.up:
            h = block(torch.cat([h, skips.pop()], dim=1), emb)
        return self.out(h).transpose(1, 2)
