"""Options of `vls serve` and the read-only state every connection shares (`Engine`)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from vls.envs.suites import SUITES, get_suite
from vls.evaluation.episode import action_space
from vls.evaluation.methods import Method, for_suite, get_method
from vls.rewards.decoding import DeltaEEF
from vls.serve.protocol import ProtocolError
from vls.serve.synthesis import ServeConfigError, check_vlm, make_vlm
from vls.steering import preset
from vls.training import checkpoint


@dataclass(frozen=True)
class ServeConfig:
    policy: str  # checkpoint folder or bundled name
    method: str = "vls"  # a vls eval method (evaluation/methods.py); not dynaguide
    steering: str | None = None  # a steering preset replacing the method's (steering/config.py)
    vlm: str = "offline"
    vlm_cache: str | None = None  # folder caching the model's requests and answers
    suite: str = "tabletop"  # the robot's action space: step size, gain, workspace, tcp offset
    seed: int = 0  # an episode's RNG seed when its first observation gives none
    max_clients: int = 8  # connections at once; more are refused (HTTP 503)
    max_message_bytes: int = 16 * 2 ** 20  # larger frames close the connection (1009)
    max_queue: int = 2  # frames buffered per connection while one is served (then TCP waits)
    idle_timeout_s: float = 60.0  # a connection silent this long is closed (1000)
    # Origin headers accepted besides none: browsers send one with every websocket handshake,
    # so the default () refuses any web page (HTTP 403); robots' clients send none
    allowed_origins: tuple[str, ...] = ()
    # keypoints must lie inside this box, metres ((x, y, z) low, high); None: the suite's
    # workspace grown by WORKSPACE_MARGIN_M on every side
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    max_state_z: float = 1e4  # largest |normalised state| accepted (z-score; OOD shifts ~100)
    actions: str = "clip"  # finite actions outside the action space: clip (counted) | refuse

    def __post_init__(self) -> None:
        if self.suite not in SUITES:
            raise ServeConfigError(f"unknown suite {self.suite!r}; known: {SUITES}")
        if self.max_clients < 1 or self.max_message_bytes < 1024 or self.max_queue < 1:
            raise ServeConfigError("max_clients and max_queue must be >= 1 and "
                                   "max_message_bytes >= 1024")
        if not (math.isfinite(self.idle_timeout_s) and self.idle_timeout_s > 0):
            raise ServeConfigError("idle_timeout_s must be a positive number")
        if not (math.isfinite(self.max_state_z) and self.max_state_z > 0):
            raise ServeConfigError("max_state_z must be a positive number")
        if self.actions not in ("clip", "refuse"):
            raise ServeConfigError(f"actions must be clip or refuse, got {self.actions!r}")
        if not all(isinstance(o, str) and o for o in self.allowed_origins):
            raise ServeConfigError("allowed_origins must be non-empty strings, e.g. "
                                   "'https://robot.example'")
        if self.workspace is not None:
            lo, hi = (np.asarray(b, dtype=float) for b in self.workspace)
            if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite([lo, hi]).all()
                                                            and (lo < hi).all()):
                raise ServeConfigError(f"workspace must be ((x, y, z) low, (x, y, z) high) with "
                                       f"low < high, finite, got {self.workspace}")
        if not 0 <= self.seed < 2 ** 63:
            raise ServeConfigError("seed must be in [0, 2**63)")
        check_vlm(self.vlm)


class ActionRefused(RuntimeError):
    """The server will not send a chunk's actions (non-finite, or outside the action space with
    `actions="refuse"`); the message says why. The episode ends."""


def resolve_method(name: str, steering: str | None) -> Method:
    try:
        method = get_method(name)
    except ValueError as e:
        raise ServeConfigError(str(e)) from None
    if method.program == "dynaguide":
        raise ServeConfigError("dynaguide needs the simulator's own state model; it is not served")
    if steering is not None:
        if not method.steered:
            raise ServeConfigError(f"--steering applies to steered methods, not {name!r}")
        try:
            method = dataclasses.replace(method, steering=preset(steering))
        except ValueError as e:
            raise ServeConfigError(str(e)) from None
    return method


WORKSPACE_MARGIN_M = 0.25  # the default keypoint workspace: the suite's, grown by this


def default_workspace(suite_name: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    ws = get_suite(suite_name).workspace
    if ws is None:
        raise ServeConfigError(f"the {suite_name} suite has no workspace; pass --workspace")
    return (tuple(v - WORKSPACE_MARGIN_M for v in ws[0]),
            tuple(v + WORKSPACE_MARGIN_M for v in ws[1]))


def suite_action_bounds(suite_name: str, action_dim: int) -> tuple[tuple[float, ...], ...]:
    """The robot's action space `(low [A], high [A])`, env units, read from the suite's env."""
    suite = get_suite(suite_name)
    env = suite.make_env(sorted(suite.tasks)[0], "none")
    try:
        low, high = (np.asarray(v, dtype=np.float64) for v in (env.action_space.low,
                                                                env.action_space.high))
    finally:
        env.close()
    if low.shape != (action_dim,):
        raise ServeConfigError(f"the policy has {action_dim} action dimensions, the "
                               f"{suite_name} robot {low.shape[0]}")
    return tuple(low.tolist()), tuple(high.tolist())


@dataclass(frozen=True)
class Engine:
    """Loaded once per server; sessions read it, never write it (the network is frozen)."""

    config: ServeConfig
    ckpt: checkpoint.Checkpoint
    method: Method
    space: DeltaEEF
    tcp_offset: tuple[float, float, float]
    workspace: tuple[tuple[float, ...], tuple[float, ...]]  # keypoints' box, metres
    action_bounds: tuple[tuple[float, ...], tuple[float, ...]]  # the robot's (low, high) [A]
    vlm: Any = None  # the VLM backend shared by sessions (None: the offline compiler)

    @classmethod
    def load(cls, config: ServeConfig) -> Engine:
        method = for_suite(resolve_method(config.method, config.steering), config.suite)
        try:
            ckpt = checkpoint.load(config.policy)
        except (checkpoint.CheckpointError, OSError) as e:
            raise ServeConfigError(f"--policy {config.policy!r}: {e}") from None
        workspace = config.workspace or default_workspace(config.suite)
        return cls(config, ckpt, method, action_space(config.suite, ckpt),
                   get_suite(config.suite).tcp_offset,
                   tuple(tuple(float(v) for v in b) for b in workspace),
                   suite_action_bounds(config.suite, ckpt.config.action_dim),
                   make_vlm(config.vlm, config.vlm_cache))

    # -- checks on what comes in and what goes out -----------------------------------------
    def check_state(self, states: np.ndarray, flat: bool) -> None:
        """Raise ProtocolError unless the policy's normaliser maps every value of `states`
        `[m, S]` to a finite number within +-max_state_z (as float32, what the policy reads);
        the message names the first value outside, e.g. `state[3]`."""
        z = self.ckpt.normalizer.obs(torch.tensor(states, dtype=torch.float32)).numpy()
        bad = ~(np.isfinite(z) & (np.abs(z) <= self.config.max_state_z))
        if not bad.any():
            return
        r, c = (int(i) for i in np.argwhere(bad)[0])
        name = f"state[{c}]" if flat else f"state[{r}, {c}]"
        norm, where = self.ckpt.normalizer, ""
        if hasattr(norm, "obs_mean"):
            lo = norm.obs_mean[c] - self.config.max_state_z * norm.obs_std[c]
            hi = norm.obs_mean[c] + self.config.max_state_z * norm.obs_std[c]
            where = f" [{lo:.6g}, {hi:.6g}]"
        raise ProtocolError(f"{name} = {states[r, c]:.6g} is outside the range the policy's "
                            f"normaliser takes{where} (|normalised| <= "
                            f"{self.config.max_state_z:g}): a sensor fault?")

    def check_keypoints(self, xyz: np.ndarray, what: str = "keypoints xyz") -> None:
        """Raise ProtocolError unless every row of `xyz` `[K, 3]` (metres) lies in the
        workspace."""
        lo, hi = (np.asarray(b) for b in self.workspace)
        out = ~((xyz >= lo) & (xyz <= hi)).all(axis=1)
        if out.any():
            i = int(np.argmax(out))
            raise ProtocolError(f"{what}[{i}] = {np.round(xyz[i], 4).tolist()} m is outside the "
                                f"server's workspace {[list(lo), list(hi)]} (--workspace)")

    def checked_actions(self, actions: np.ndarray) -> tuple[np.ndarray, int]:
        """The last check before actions `[n, A]` leave the server -> (float32 actions inside
        the action space, how many values were clipped), or ActionRefused."""
        actions = np.asarray(actions, dtype=np.float32)
        if not np.isfinite(actions).all():
            rows = sorted({int(r) for r in np.argwhere(~np.isfinite(actions))[:, 0]})
            raise ActionRefused(f"the chunk's actions are not finite (rows {rows} of "
                                f"{len(actions)}); nothing was sent")
        lo, hi = (np.asarray(b, dtype=np.float32) for b in self.action_bounds)
        outside = int(((actions < lo) | (actions > hi)).sum())
        if outside and self.config.actions == "refuse":
            raise ActionRefused(f"{outside} action values lie outside the action space "
                                f"[{list(lo)}, {list(hi)}] (largest |a| "
                                f"{float(np.abs(actions).max()):.4g}); nothing was sent "
                                "(--actions refuse)")
        return (np.clip(actions, lo, hi) if outside else actions), outside

    def metadata(self) -> dict:
        """Sent to each client on connect (openpi's metadata frame)."""
        c, m = self.ckpt.config, self.method
        return {"server": "vls", "protocol": 1, "policy": self.config.policy,
                "policy_kind": c.policy, "method": m.name, "steered": m.steered,
                "particles": m.steering.particles if m.steered else 1, "vlm": self.config.vlm,
                "suite": self.config.suite, "obs_dim": c.obs_dim, "action_dim": c.action_dim,
                "n_obs": c.n_obs, "horizon": c.horizon, "n_action_steps": c.n_action_steps,
                "action_low": list(self.action_bounds[0]),
                "action_high": list(self.action_bounds[1]),
                "workspace": [list(b) for b in self.workspace],
                "fields": {"observation": ["state", "prompt", "reset", "seed", "keypoints",
                                           "image"],
                           "response": ["actions", "server_timing", "steering"]}}
