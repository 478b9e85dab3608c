"""Training windows from recorded demonstrations, and the normaliser stored with a checkpoint.

A window at step t of an episode of N steps: the observation history `[n_obs, S]` (steps
t - n_obs + 1 .. t, the first observation repeated before the start) and the action chunk
`[horizon, A]` (steps t .. t + horizon - 1, the last action repeated past the end), as in
Chi et al.'s diffusion policy. Actions are min-max normalised to [-1, 1] per dimension;
observations are standardised with a floor on the scale, so dimensions that never vary in the
demonstrations (an object's z, a drawer's y) do not turn small shifts into huge inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vls.envs.demos import load_demos

LANG_STD_FLOOR = 0.1  # instruction embeddings (RMS 1 per dimension): see Normalizer.fit_language


@dataclass(frozen=True)
class Normalizer:
    obs_mean: tuple[float, ...]
    obs_std: tuple[float, ...]
    act_low: tuple[float, ...]
    act_high: tuple[float, ...]
    # instruction embeddings, standardised over the training instructions (empty: no language)
    lang_mean: tuple[float, ...] = ()
    lang_std: tuple[float, ...] = ()

    @classmethod
    def fit(cls, obs: np.ndarray, actions: np.ndarray, std_floor: float) -> Normalizer:
        lo, hi = actions.min(axis=0), actions.max(axis=0)
        hi = np.where(hi - lo < 1e-6, lo + 1e-6, hi)
        return cls(tuple(obs.mean(axis=0).tolist()),
                   tuple(np.maximum(obs.std(axis=0), std_floor).tolist()),
                   tuple(lo.tolist()), tuple(hi.tolist()))

    def fit_language(self, embeddings: np.ndarray) -> Normalizer:
        """The same normaliser, also standardising instruction embeddings `[N, E]` (one row per
        training instruction): a sentence encoder puts similar instructions (LIBERO-spatial's
        differ in two words) at cosine 0.9 and more, and standardising over the instructions
        trained on brings out the directions that tell them apart. The floor keeps a dimension
        that never varied in training from turning a new instruction into huge inputs."""
        from dataclasses import replace

        return replace(self, lang_mean=tuple(embeddings.mean(axis=0).tolist()),
                       lang_std=tuple(np.maximum(embeddings.std(axis=0),
                                                 LANG_STD_FLOOR).tolist()))

    def lang(self, e: torch.Tensor) -> torch.Tensor:
        mean = torch.tensor(self.lang_mean, dtype=e.dtype)
        return (e - mean) / torch.tensor(self.lang_std, dtype=e.dtype)

    def obs(self, x: torch.Tensor) -> torch.Tensor:
        mean = torch.tensor(self.obs_mean, dtype=x.dtype)
        return (x - mean) / torch.tensor(self.obs_std, dtype=x.dtype)

    def act(self, a: torch.Tensor) -> torch.Tensor:
        lo, hi = (torch.tensor(v, dtype=a.dtype) for v in (self.act_low, self.act_high))
        return 2.0 * (a - lo) / (hi - lo) - 1.0

    def unact(self, a: torch.Tensor) -> torch.Tensor:
        lo, hi = (torch.tensor(v, dtype=a.dtype) for v in (self.act_low, self.act_high))
        return (a + 1.0) / 2.0 * (hi - lo) + lo

    def to_dict(self) -> dict:
        return {k: list(getattr(self, k)) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d: dict) -> Normalizer:
        return cls(**{k: tuple(d[k]) for k in cls.__dataclass_fields__ if k in d})


class Demo(tuple):
    """One successful demonstration: `(states [N, S], actions [N, A], task)`, and its
    `.instruction` (what a language-conditioned policy reads)."""

    instruction: str = ""

    def __new__(cls, states: np.ndarray, actions: np.ndarray, task: str,
                instruction: str = "") -> Demo:
        self = super().__new__(cls, (states, actions, task))
        self.instruction = instruction
        return self


def read_episodes(data: str | Path) -> list[Demo]:
    """The successful demonstrations in a folder of .hdf5 files, one file, or several of
    either separated by commas (e.g. two runs of `vls collect` over other seeds)."""
    files = []
    for part in str(data).split(","):
        path = Path(part)
        found = sorted(path.glob("*.hdf5")) if path.is_dir() else [path]
        if not found:
            raise FileNotFoundError(f"no .hdf5 demonstration files in {path}")
        files += found
    out = []
    for f in files:
        attrs, episodes = load_demos(f)
        out += [Demo(e.obs["state"].astype(np.float32), e.actions.astype(np.float32),
                     str(attrs.get("task", f.stem)), e.instruction)
                for e in episodes if e.success]
    if not out:
        raise ValueError(f"no successful demonstrations in {data}")
    dims = {(s.shape[1], a.shape[1]) for s, a, _ in out}
    if len(dims) != 1:
        raise ValueError(f"demonstrations disagree on state / action sizes: {sorted(dims)}")
    return out


def windows(episodes: list[tuple[np.ndarray, np.ndarray, str]], n_obs: int,
            horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """All windows: observation histories `[W, n_obs, S]` and action chunks `[W, horizon, A]`."""
    obs_w, act_w = [], []
    for states, actions, _ in episodes:
        n = len(actions)
        t = np.arange(n)
        oi = np.clip(t[:, None] + np.arange(-n_obs + 1, 1)[None], 0, n - 1)
        ai = np.clip(t[:, None] + np.arange(horizon)[None], 0, n - 1)
        obs_w.append(states[oi])
        act_w.append(actions[ai])
    return np.concatenate(obs_w), np.concatenate(act_w)
