"""The prompts, from the files in `vls/vlm/prompts/` (string.Template, `$name` placeholders).

The primitives' signatures and the sandbox's allow-list are filled in from the code
(`vls.rewards.primitives`, `vls.rewards.sandbox`), so the prompt always describes what the
validator accepts. Numbers in prompts are printed with fixed precision (xyz to the millimetre,
rewards to 3 decimals), so the same situation gives the same request text and the same cache key.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Sequence
from functools import cache
from importlib import resources
from string import Template

from vls.rewards import primitives, sandbox
from vls.rewards.program import Keypoint, RewardProgram

IMAGE_NOTE = ("The attached image shows the scene with the keypoint ids drawn on it.")


def read(name: str) -> str:
    return resources.files("vls.vlm").joinpath(f"prompts/{name}").read_text()


def _fill(name: str, **values: str) -> str:
    return Template(read(name)).substitute(**values)


def keypoint_table(keypoints: Sequence[Keypoint]) -> str:
    """One line per keypoint: `id  label  [x, y, z]` (metres, millimetre precision)."""
    return "\n".join(f"{k.id:3d}  {k.label!r:24s} [{k.xyz[0]:.3f}, {k.xyz[1]:.3f}, "
                     f"{k.xyz[2]:.3f}]" for k in keypoints)


def primitives_list() -> str:
    lines = []
    for name, fn in primitives.PRIMITIVES.items():
        doc = " ".join((inspect.getdoc(fn) or "").split())
        lines.append(f"- `{name}{inspect.signature(fn)}`: {doc}")
    head = " ".join((inspect.getdoc(primitives) or "").split("\n\n")[1].split())
    return f"{head}\n" + "\n".join(lines)


def _names(names: Sequence[str] | frozenset) -> str:
    return ", ".join(sorted(names))


@cache
def program_system() -> str:
    """The system text of every synthesis request."""
    ex = json.loads(read("examples.json"))
    kps = [Keypoint(k["id"], k["label"], tuple(k["xyz"])) for k in ex["keypoints"]]
    examples = "\n\n".join(
        f"Instruction: {e['instruction']}\nAnswer:\n{json.dumps(e['answer'], indent=1)}"
        for e in ex["examples"])
    return _fill(
        "program_system.md", builtins=_names(sandbox.SAFE_BUILTIN_NAMES),
        torch_functions=_names(sandbox.TORCH_FUNCTIONS), torch_bounded=_names(
            sandbox.TORCH_BOUNDED), torch_constants=_names(sandbox.TORCH_CONSTANTS),
        linalg=_names(sandbox.LINALG_FUNCTIONS), functional=_names(sandbox.FUNCTIONAL),
        math_names=_names(sandbox.MATH_NAMES),
        tensor_attributes=_names(sandbox.TENSOR_ATTRIBUTES), primitives=primitives_list(),
        schema=read("program_response.schema.json").strip(),
        example_keypoints=keypoint_table(kps), examples=examples)


def program_user(instruction: str, keypoints: Sequence[Keypoint], has_image: bool) -> str:
    return _fill("program_user.md", instruction=instruction.strip(),
                 keypoints=keypoint_table(keypoints), image_note=IMAGE_NOTE if has_image else "")


def repair_user(original: str, answer: str, error: str, limit: int = 6000) -> str:
    """The repair request: the original request, the rejected answer (cut to `limit` chars)
    and why it was rejected."""
    if len(answer) > limit:
        answer = answer[:limit] + f"\n... ({len(answer) - limit} more characters cut)"
    return _fill("repair_user.md", original=original, answer=answer, error=error[:2000])


@cache
def decision_system() -> str:
    return _fill("decision_system.md", schema=read("decision_response.schema.json").strip())


def decision_user(program: RewardProgram, stage: int, chunk: int, event: str, reward: float,
                  history: Sequence[dict], has_image: bool, keep: int = 8) -> str:
    stages = "\n".join(f"{i}: {s.name}, {s.advance:.2f} / {s.reinforce:.2f}, "
                       f"{s.gripper or 'none'}" for i, s in enumerate(program.stages))
    rows = []
    for h in list(history)[-keep:]:
        d = h.get("decision", {})
        goto = f" {d.get('stage')}" if d.get("action") == "goto" else ""
        who = "offline rules" if h.get("manager") == "offline" else "model"
        rows.append(f"- chunk {h.get('chunk')}, stage {h.get('stage')}, event "
                    f"{h.get('event')} -> {d.get('action')}{goto} ({who})")
    name = program.stages[stage].name if 0 <= stage < len(program.stages) else "?"
    return _fill("decision_user.md", task=program.task, stages=stages, stage=str(stage),
                 stage_name=name, chunk=str(chunk), event=event,
                 reward="n/a" if reward != reward else f"{reward:.3f}",
                 history="\n".join(rows) or "(none)",
                 image_note=("The attached image is the current camera view." if has_image
                             else ""))
