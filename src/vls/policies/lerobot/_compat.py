"""Importing LeRobot next to this project's stack: the version check and two known frictions.

Supported: lerobot >= 0.4.4, < 0.7. Run in CI: 0.4.4 (the last release for Python 3.11) with
torch 2.13 (CPU), transformers 5 and huggingface-hub 2, installed with `--no-deps` (its own pins
say torch < 2.11, hub < 0.36). 0.5 .. 0.6.1 need Python 3.12; the hooks used here
(`DiffusionModel.conditional_sample(batch_size, global_cond, generator, noise)`, the flow models'
`sample_actions(..., noise=None)`, `sample_noise(shape, device)` and keyword calls of
`denoise_step(x_t=..., timestep=..., **prefix)`) were checked against their sources, not run.

Frictions, each handled only where it occurs:

- torchvision 0.28.0, the release built for torch 2.13, ships as a CUDA build. On the CPU torch
  its C++ ops do not load, and its pure-Python part then fails at import
  (`operator torchvision::nms does not exist`, from two unconditional fake registrations), which
  also breaks every transformers import that touches torchvision. When, and only when, those ops
  cannot load, `ensure_torchvision_importable` defines the two missing op schemas (no kernels:
  calling `torchvision.ops.nms` still raises). Nothing LeRobot's diffusion or flow policies run
  uses torchvision's C++ ops.
- lerobot 0.4.x's `lerobot.policies/__init__` imports GR00T, whose config class is a dataclass
  that transformers 5's `PretrainedConfig` rejects (`non-default argument 'backbone_cfg' follows
  default argument`). With transformers >= 5 and lerobot < 0.5 the `lerobot.policies.groot`
  package is registered without running its `__init__`, so the other policies import; importing
  GR00T itself still fails, as it would anyway.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import sys
import types
from pathlib import Path

MIN_VERSION = (0, 4, 4)
MAX_VERSION_EXCLUSIVE = (0, 7, 0)
SUPPORTED = ">=0.4.4,<0.7"
TESTED = ("0.4.4",)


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
            "vls.policies.lerobot needs lerobot (supported: " + SUPPORTED + "). On Python 3.11: "
            "`make lerobot` (a venv of its own, .venv-lerobot), or pip install "
            "'vls[lerobot]' then `pip install --no-deps lerobot==0.4.4`.") from None


def check_version(version: str | None = None) -> str:
    """Raise LeRobotUnavailable unless `version` (default: the installed one) is supported."""
    version = lerobot_version() if version is None else version
    v = _parse(version)
    if not MIN_VERSION <= v < MAX_VERSION_EXCLUSIVE:
        raise LeRobotUnavailable(
            f"lerobot {version} is not supported by vls.policies.lerobot (supported: {SUPPORTED}; "
            f"tested: {', '.join(TESTED)}). The hooked methods (DiffusionModel.conditional_sample, "
            "the flow models' sample_actions / denoise_step) are only known to keep their "
            "signatures within that range.")
    return version


_TORCHVISION_STANDIN = None  # the torch.library.Library that holds the stand-in schemas


def ensure_torchvision_importable() -> bool:
    """Make a torchvision whose C++ ops cannot load importable; True if stand-ins were defined."""
    global _TORCHVISION_STANDIN
    if _TORCHVISION_STANDIN is not None or "torchvision" in sys.modules:
        return False
    spec = importlib.util.find_spec("torchvision")
    if spec is None or spec.origin is None:
        return False
    import torch

    libs = sorted(Path(spec.origin).parent.glob("_C*.so"))
    if libs:
        try:
            torch.ops.load_library(str(libs[0]))
            return False  # the real ops load: nothing to do
        except (OSError, ImportError, RuntimeError):
            pass
    lib = torch.library.Library("torchvision", "DEF")
    for schema in ("nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
                   "qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor"):
        lib.define(schema)
    _TORCHVISION_STANDIN = lib
    return True


def _skip_groot_init(version: str) -> None:
    if "lerobot.policies" in sys.modules or _parse(version) >= (0, 5, 0):
        return
    try:
        transformers_major = _parse(importlib.metadata.version("transformers"))[0]
    except importlib.metadata.PackageNotFoundError:
        return
    if transformers_major < 5:
        return
    spec = importlib.util.find_spec("lerobot")
    if spec is None or spec.origin is None:
        return
    groot = Path(spec.origin).parent / "policies" / "groot"
    name = "lerobot.policies.groot"
    if groot.is_dir() and name not in sys.modules:
        module = types.ModuleType(name, "GR00T (its __init__ skipped by vls: transformers 5)")
        module.__path__ = [str(groot)]
        module.__package__ = name
        sys.modules[name] = module


def import_lerobot() -> str:
    """Check the version and prepare the imports; returns the lerobot version."""
    version = check_version()
    ensure_torchvision_importable()
    _skip_groot_init(version)
    return version
