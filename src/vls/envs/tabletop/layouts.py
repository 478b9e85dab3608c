"""Scene layouts: the training distribution and the named out-of-distribution perturbations.

Training (`none`): each part's base within +-1.5-3 cm (x) / +-2 cm (y) of its default place,
the other parts' states random (drawer open or closed, window left or right, lever up or down),
cubes anywhere in x in [-0.2, 0.15], y in [0.50, 0.64] (at least 8 cm apart). Perturbations:
  position     cubes at y in [0.70, 0.78] (behind the training box) and the parts swapped
               left / right (mirrored in x about where each is worked)
  distractor   the three distractor objects (unseen colours and shapes) placed among the cubes
  appearance   cubes recoloured to unseen shades and the parts' materials recoloured
  instruction  a phrasing held out of the training templates, or (cube tasks, half the seeds)
               the cube named by its place ("the leftmost cube") instead of its colour, on the
               training layouts. The play policy takes no instruction, so this shifts neither
               the scene nor the policy's input: it tests the reward writer's reading (the
               offline compiler, frozen against these phrasings, covers 12 of the 32; a VLM)
               and the grounding of names by place (BENCHMARKS.md, compiler coverage)
Each layout is a seeded, reproducible function of (task, ood, seed).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vls.envs.tabletop.scene import CUBES, DISTRACTORS, PART_POS, PART_X_OFFSET
from vls.envs.tabletop.tasks import TASKS, TabletopTask

OOD_KINDS = ("none", "position", "distractor", "appearance", "instruction")
CUBE_X, CUBE_Y = (-0.2, 0.15), (0.50, 0.64)
OOD_CUBE_Y = (0.70, 0.78)
MIN_GAP = 0.08
JITTER_X = {"drawer": 0.03, "window": 0.015, "buttonbox": 0.03, "lever": 0.015}
SHADES = {"red": (0.45, 0.05, 0.05), "blue": (0.05, 0.55, 0.9), "pink": (0.75, 0.2, 0.9)}
PART_COLOURS = {"drawer_beige": (0.55, 0.35, 0.2), "window_red": (0.2, 0.3, 0.6),
                "btn_yellow": (0.3, 0.8, 0.8), "lever_blue": (0.9, 0.5, 0.1)}


@dataclass
class Layout:
    part_pos: dict[str, tuple[float, float, float]]
    part_state: dict[str, float]  # fraction of each joint's range
    cubes: dict[str, tuple[float, float]]  # xy, metres
    distractors: dict[str, tuple[float, float]] = field(default_factory=dict)
    cube_rgba: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    material_rgba: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    instruction: str = ""

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _spots(rng: np.random.Generator, n: int, xs: tuple, ys: tuple, taken: list) -> list:
    out = []
    for _ in range(2000):
        p = (float(rng.uniform(*xs)), float(rng.uniform(*ys)))
        if all(np.hypot(p[0] - q[0], p[1] - q[1]) >= MIN_GAP for q in taken + out):
            out.append(p)
            if len(out) == n:
                return out
    raise RuntimeError("could not place the objects apart")


def sample_layout(task: TabletopTask, ood: str, seed: int) -> Layout:
    if ood not in OOD_KINDS:
        raise ValueError(f"unknown perturbation {ood!r}; known: {OOD_KINDS}")
    rng = np.random.default_rng([seed, sorted(TASKS).index(task.name), OOD_KINDS.index(ood)])
    part_pos = {p: (x + float(rng.uniform(-1, 1)) * JITTER_X[p],
                    y + float(rng.uniform(-0.02, 0.02)), z) for p, (x, y, z) in PART_POS.items()}
    state = {"drawer": float(rng.integers(2)), "window": float(rng.integers(2)),
             "buttonbox": 0.0, "lever": float(rng.integers(2))}
    if task.part is not None:
        state[task.part] = task.start
    if ood == "position":  # parts swapped left / right, cubes behind their training box
        part_pos = {p: (-x - 2 * PART_X_OFFSET[p], y, z) for p, (x, y, z) in part_pos.items()}
        cubes = dict(zip(CUBES, _spots(rng, len(CUBES), CUBE_X, OOD_CUBE_Y, []), strict=True))
    else:
        cubes = dict(zip(CUBES, _spots(rng, len(CUBES), CUBE_X, CUBE_Y, []), strict=True))
    layout = Layout(part_pos, state, cubes)
    if ood == "distractor":
        spots = _spots(rng, len(DISTRACTORS), (-0.25, 0.25), (0.45, 0.68), list(cubes.values()))
        layout.distractors = dict(zip(DISTRACTORS, spots, strict=True))
    if ood == "appearance":
        layout.cube_rgba = dict(SHADES)
        layout.material_rgba = dict(PART_COLOURS)
    phrasings = task.held_out if ood == "instruction" else task.instructions
    layout.instruction = phrasings[int(rng.integers(len(phrasings)))]
    if ood == "instruction" and task.cube is not None and rng.random() < 0.5:
        layout.instruction = relational_instruction(task, cubes)
    return layout


def relational_instruction(task: TabletopTask, cubes: dict[str, tuple[float, float]]) -> str:
    """The task's cube named by where it is, not by its colour (a target form absent from the
    training templates): "lift the leftmost cube", "push the middle cube to the right"."""
    order = sorted(cubes, key=lambda c: cubes[c][0])
    where = {0: "leftmost", len(order) - 1: "rightmost"}.get(order.index(task.cube), "middle")
    if task.motion == "lift":
        return f"lift the {where} cube"
    return f"push the {where} cube to the {task.motion}"


def in_training_range(layout: Layout) -> bool:
    """Whether every cube lies in the training box and the parts are on their usual sides."""
    cubes_in = all(CUBE_X[0] <= x <= CUBE_X[1] and CUBE_Y[0] <= y <= CUBE_Y[1]
                   for x, y in layout.cubes.values())
    sides = all(np.sign(layout.part_pos[p][0] + PART_X_OFFSET[p]) == np.sign(x + PART_X_OFFSET[p])
                for p, (x, _, _) in PART_POS.items() if abs(x) > 0.1)
    return cubes_in and sides
