"""Options of `vls serve` and the read-only state every connection shares (`Engine`)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from vls.envs.suites import SUITES, get_suite
from vls.evaluation.episode import action_space
from vls.evaluation.methods import Method, get_method
from vls.rewards.decoding import DeltaEEF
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
    idle_timeout_s: float = 300.0  # a connection silent this long is closed (1000)

    def __post_init__(self) -> None:
        if self.suite not in SUITES:
            raise ServeConfigError(f"unknown suite {self.suite!r}; known: {SUITES}")
        if self.max_clients < 1 or self.max_message_bytes < 1024:
            raise ServeConfigError("max_clients must be >= 1 and max_message_bytes >= 1024")
        if not (math.isfinite(self.idle_timeout_s) and self.idle_timeout_s > 0):
            raise ServeConfigError("idle_timeout_s must be a positive number")
        if not 0 <= self.seed < 2 ** 63:
            raise ServeConfigError("seed must be in [0, 2**63)")
        check_vlm(self.vlm)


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


@dataclass(frozen=True)
class Engine:
    """Loaded once per server; sessions read it, never write it (the network is frozen)."""

    config: ServeConfig
    ckpt: checkpoint.Checkpoint
    method: Method
    space: DeltaEEF
    tcp_offset: tuple[float, float, float]
    vlm: Any = None  # the VLM backend shared by sessions (None: the offline compiler)

    @classmethod
    def load(cls, config: ServeConfig) -> Engine:
        method = resolve_method(config.method, config.steering)
        try:
            ckpt = checkpoint.load(config.policy)
        except (checkpoint.CheckpointError, OSError) as e:
            raise ServeConfigError(f"--policy {config.policy!r}: {e}") from None
        return cls(config, ckpt, method, action_space(config.suite, ckpt),
                   get_suite(config.suite).tcp_offset, make_vlm(config.vlm, config.vlm_cache))

    def metadata(self) -> dict:
        """Sent to each client on connect (openpi's metadata frame)."""
        c, m = self.ckpt.config, self.method
        return {"server": "vls", "protocol": 1, "policy": self.config.policy,
                "policy_kind": c.policy, "method": m.name, "steered": m.steered,
                "particles": m.steering.particles if m.steered else 1, "vlm": self.config.vlm,
                "suite": self.config.suite, "obs_dim": c.obs_dim, "action_dim": c.action_dim,
                "n_obs": c.n_obs, "horizon": c.horizon, "n_action_steps": c.n_action_steps,
                "fields": {"observation": ["state", "prompt", "reset", "seed", "keypoints",
                                           "image"],
                           "response": ["actions", "server_timing", "steering"]}}
