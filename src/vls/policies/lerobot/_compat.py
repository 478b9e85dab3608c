"""Importing LeRobot next to this project's stack: the version check.

Supported and tested: lerobot 0.7.x, LeRobot's current release line (0.7.1 in CI), installed the
ordinary way with its own dependencies (Python >= 3.12, numpy 2, torch 2.14, transformers 5.22;
`make lerobot` builds .venv-lerobot). The hooks used here are
`DiffusionModel.conditional_sample(batch_size, global_cond, generator, noise)`, the flow models'
`sample_actions(..., noise=None)`, `sample_noise(shape, device)` and keyword calls of
`denoise_step(x_t=..., timestep=..., **prefix)` (SmolVLA, PI0, PI05): the adapter tests run them
against 0.7.1. Earlier releases (0.4.x on Python 3.11) are no longer run, so they are refused.
"""

from __future__ import annotations

import importlib.metadata

MIN_VERSION = (0, 7, 1)
MAX_VERSION_EXCLUSIVE = (0, 8, 0)
SUPPORTED = ">=0.7.1,<0.8"
TESTED = ("0.7.1",)


class LeRobotUnavailable(ImportError):
    """LeRobot is not installed, or its installed version is not supported."""


def _parse(version: str) -> tuple[int, ...]:
    parts = []
    for p in version.split(".")[:3]:
        digits = "".join(ch for ch in p if ch.isdigit()) or "0"
        parts.append(int(digits))
        if not p.isdigit():
            break
    return tuple(parts + [0] * (3 - len(parts)))


def lerobot_version() -> str:
    """The installed lerobot version; raises LeRobotUnavailable when it is not installed."""
    try:
        return importlib.metadata.version("lerobot")
    except importlib.metadata.PackageNotFoundError:
        raise LeRobotUnavailable(
            f"vls.policies.lerobot needs lerobot {SUPPORTED} (tested: {', '.join(TESTED)}), "
            "which needs Python >= 3.12: `make lerobot` (a venv of its own, .venv-lerobot), or "
            "pip install 'vls[lerobot]' on Python 3.12.") from None


def check_version(version: str | None = None) -> str:
    """Raise LeRobotUnavailable unless `version` (default: the installed one) is supported."""
    version = lerobot_version() if version is None else version
    v = _parse(version)
    if not MIN_VERSION <= v < MAX_VERSION_EXCLUSIVE:
        raise LeRobotUnavailable(
            f"lerobot {version} is not supported by vls.policies.lerobot (supported: {SUPPORTED}; "
            f"tested: {', '.join(TESTED)}). The hooked methods (DiffusionModel.conditional_sample, "
            "the flow models' sample_actions / denoise_step) are only known to keep their "
            "signatures within that range: pip install 'lerobot==0.7.1'.")
    return version


def import_lerobot() -> str:
    """Check the version; returns the lerobot version."""
    return check_version()
