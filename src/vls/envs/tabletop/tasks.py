"""Tabletop tasks: groups, instruction templates, start states and success checks on sim state.

Success in the spirit of CALVIN: an articulated part has moved through 60 % of its joint range
in the instructed direction; a cube is lifted >= 5 cm, or pushed >= 5 cm along the instructed
direction (world x: left = -x, right = +x). Checks read the simulator state only.
"""

from __future__ import annotations

from dataclasses import dataclass

from vls.envs.tabletop.scene import CUBES, JOINTS

FRACTION = 0.6  # of the joint range
LIFT_M = 0.05
PUSH_M = 0.05


@dataclass(frozen=True)
class TabletopTask:
    name: str
    group: str  # "articulated" | "movable"
    instructions: tuple[str, ...]  # training templates
    held_out: tuple[str, ...]  # phrasings for the `instruction` perturbation
    part: str | None = None  # articulated: the part and the joint direction
    start: float = 0.0  # the part's joint value at reset (a fraction of its range, 0..1)
    goal: float = 1.0  # the fraction it must reach
    cube: str | None = None  # movable: which cube and what to do with it
    motion: str = ""  # "lift" | "left" | "right"


def _cube_tasks() -> list[TabletopTask]:
    tasks = []
    for c in CUBES:
        tasks.append(TabletopTask(
            f"lift-{c}", "movable",
            (f"lift the {c} cube", f"pick up the {c} block", f"raise the {c} cube"),
            (f"hoist the {c} cube into the air", f"grab the {c} one and lift it"),
            cube=c, motion="lift"))
        for side in ("left", "right"):
            tasks.append(TabletopTask(
                f"push-{c}-{side}", "movable",
                (f"push the {c} cube to the {side}", f"slide the {c} block {side}",
                 f"move the {c} cube {side}"),
                (f"nudge the {c} one towards the {side}", f"shove the {c} cube {side}wards"),
                cube=c, motion=side))
    return tasks


TASKS: dict[str, TabletopTask] = {t.name: t for t in (
    TabletopTask("open-drawer", "articulated",
                 ("open the drawer", "pull the drawer open", "slide the drawer out"),
                 ("yank the drawer out", "get the drawer open"), part="drawer", start=0.0,
                 goal=FRACTION),
    TabletopTask("close-drawer", "articulated",
                 ("close the drawer", "push the drawer shut", "shut the drawer"),
                 ("push the drawer back in", "make the drawer closed"), part="drawer",
                 start=1.0, goal=1.0 - FRACTION),
    TabletopTask("slide-window-right", "articulated",
                 ("slide the window to the right", "move the window right",
                  "push the window right"),
                 ("shift the sliding pane rightwards", "open the window to the right"),
                 part="window", start=0.0, goal=FRACTION),
    TabletopTask("slide-window-left", "articulated",
                 ("slide the window to the left", "move the window left",
                  "push the window left"),
                 ("shift the sliding pane leftwards", "open the window to the left"),
                 part="window", start=1.0, goal=1.0 - FRACTION),
    TabletopTask("press-button", "articulated",
                 ("press the button", "push the button", "hit the button"),
                 ("push in the red button", "give the button a press"), part="buttonbox",
                 start=0.0, goal=FRACTION),
    TabletopTask("lever-down", "articulated",
                 ("push the lever down", "move the lever down", "lower the lever"),
                 ("pull the lever downwards", "flip the lever down"), part="lever",
                 start=0.0, goal=FRACTION),
    TabletopTask("lever-up", "articulated",
                 ("lift the lever up", "move the lever up", "raise the lever"),
                 ("pull the lever upwards", "flip the lever up"), part="lever", start=0.9,
                 goal=0.9 - FRACTION),
    *_cube_tasks(),
)}

# Fraction 0 -> 1 of each part's range, in the direction the name says (drawer: closed -> open,
# window: left -> right, button: out -> in, lever: horizontal -> down).
PART_SIGN = {"drawer": -1.0, "window": 1.0, "buttonbox": -1.0, "lever": 1.0}


def part_fraction(model, data, part: str) -> float:
    """The part's joint value as a fraction of its range, 0 at rest, 1 at the far end."""
    j = model.joint(JOINTS[part])
    lo, hi = j.range
    q = float(data.qpos[model.jnt_qposadr[j.id]])
    f = (q - lo) / (hi - lo) if PART_SIGN[part] > 0 else (hi - q) / (hi - lo)
    return min(1.0, max(0.0, f))  # soft joint limits let q pass a limit by a hair


def fraction_to_q(model, part: str, fraction: float) -> float:
    lo, hi = model.joint(JOINTS[part]).range
    return lo + fraction * (hi - lo) if PART_SIGN[part] > 0 else hi - fraction * (hi - lo)


def success(task: TabletopTask, model, data, start_cube: dict[str, tuple] | None) -> bool:
    """Whether the simulator state satisfies the task."""
    if task.part is not None:
        f = part_fraction(model, data, task.part)
        return f >= task.goal if task.goal > task.start else f <= task.goal
    pos = data.body(f"{task.cube}_cube").xpos
    x0, _, z0 = start_cube[task.cube]
    if task.motion == "lift":
        return bool(pos[2] - z0 >= LIFT_M)
    moved = pos[0] - x0
    return bool((moved <= -PUSH_M) if task.motion == "left" else (moved >= PUSH_M))
