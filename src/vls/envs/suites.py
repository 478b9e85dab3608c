"""The benchmark suites by name: their tasks, perturbations and environment constructors."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

SUITES = ("tabletop", "metaworld")


@dataclass(frozen=True)
class Suite:
    name: str
    tasks: dict[str, Any]  # name -> task (with .group and .instructions)
    ood_kinds: tuple[str, ...]
    make_env: Callable[[str, str], Any]  # (task, ood) -> env


def get_suite(name: str) -> Suite:
    if name == "tabletop":
        from vls.envs.tabletop.env import TabletopEnv
        from vls.envs.tabletop.layouts import OOD_KINDS
        from vls.envs.tabletop.tasks import TASKS

        return Suite(name, TASKS, OOD_KINDS, TabletopEnv)
    if name == "metaworld":
        from vls.envs.metaworld import OOD_KINDS, TASKS, MetaWorldEnv

        return Suite(name, TASKS, OOD_KINDS, MetaWorldEnv)
    raise ValueError(f"unknown suite {name!r}; known: {SUITES}")
