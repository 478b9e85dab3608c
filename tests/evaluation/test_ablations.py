"""Each ablation changes one thing of `vls` (issue 20): one steering option or one controller
option, nothing else."""

import dataclasses

import pytest

from vls.evaluation.methods import ABLATIONS, get_method


def _differences(a, b) -> dict:
    out = {}
    for part in ("steering", "controller"):
        x, y = getattr(a, part), getattr(b, part)
        out |= {f"{part}.{f.name}": (getattr(x, f.name), getattr(y, f.name))
                for f in dataclasses.fields(x) if getattr(x, f.name) != getattr(y, f.name)}
    for f in ("steered", "program", "prior", "particles"):
        if getattr(a, f) != getattr(b, f):
            out[f] = (getattr(a, f), getattr(b, f))
    return out


@pytest.mark.parametrize("name", ABLATIONS)
def test_an_ablation_changes_one_option(name):
    diff = _differences(get_method("vls"), get_method(name))
    assert len(diff) == 1, diff


def test_the_selection_ablation_is_the_papers_draw():
    assert _differences(get_method("vls"), get_method("vls-sample")) == {
        "steering.selection": ("best", "sample")}
