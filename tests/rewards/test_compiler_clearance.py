"""A carried object is lifted and carried over what stands in its way to the target."""

import pytest
import torch

from vls.rewards.compiler import CLEAR_M, compile_instruction
from vls.rewards.program import Keypoint
from vls.rewards.scene import Scene

LIBERO = {"front": (1.0, 0.0), "ahead": (1.0, 0.0), "closing_axis": (0.0, 1.0)}
TABLE_Z = 0.905  # the lowest grounded point: the plate's rim on the table


def scene(rack_y: float) -> list[Keypoint]:
    """A bowl going to a plate 30 cm along +y, a tall rack (its visible box from the table to
    1.19 m, centre 1.0475; its surface points, cluster members, no higher than 1.04) half way
    along at y offset `rack_y` from the line, a wooden cabinet holding a drawer beside."""
    pts = [("akita black bowl 1", (0.0, 0.0, 0.928)),
           ("akita black bowl 1 point 1", (0.0, 0.05, 0.95)),
           ("plate 1", (0.0, 0.30, 0.912)), ("plate 1 point 1", (0.0, 0.37, TABLE_Z)),
           ("wine rack 1", (rack_y, 0.15, 1.0475)), ("wine rack 1 point 1", (rack_y, 0.13, 1.04)),
           ("wooden cabinet 1", (0.25, 0.0, 1.02)),
           ("wooden cabinet 1 top drawer", (0.15, 0.0, 1.09))]
    return [Keypoint(i, label, xyz) for i, (label, xyz) in enumerate(pts)]


def carry_path(start, height: float, end) -> torch.Tensor:
    """Up from `start` to `height`, across, and over `end` at that height: [1, 17, 3]."""
    s, e = torch.tensor(start), torch.tensor(end)
    up = [s + (torch.tensor([*s[:2], height]) - s) * w for w in torch.linspace(0, 1, 5)]
    across = [torch.tensor([*(s[:2] + (e[:2] - s[:2]) * w), height])
              for w in torch.linspace(0, 1, 13)[1:]]
    return torch.stack(up + across)[None]


@pytest.mark.parametrize("rack_y", [0.0, 0.40])
def test_the_lift_and_carry_clear_a_rack_in_the_way_and_only_then(rack_y):
    program = compile_instruction("put the bowl on the plate", scene(rack_y), **LIBERO)
    assert [s.name for s in program.stages] == ["grasp", "lift", "carry", "place"]
    kp = program.keypoint_tensor()
    grip = torch.ones(1, 16)
    lift, carry = program.stage_function(1), program.stage_function(2)
    # the rack's top from its box (2 * 1.0475 - the table), CLEAR_M over it, the bowl's bottom
    # half its height (2.2 cm) under its centre
    clear = 2 * 1.0475 - TABLE_Z + CLEAR_M + 0.022
    low, high = 0.928 + 0.05, clear + 0.01  # the lift without an obstacle asks 4 cm
    start, end = (0.0, 0.0, 0.928), (0.0, 0.30, 0.0)

    def scores(height):
        path = carry_path(start, height, end)
        lifted = path[:, 4:]  # the carry starts where the lift ended
        moved = kp.clone()
        moved[0] = lifted[0, 0]  # the tracked bowl is in the hand
        return float(lift(path, kp, grip)), float(carry(lifted, moved, grip[:, :12]))

    (lift_low, carry_low), (lift_high, carry_high) = scores(low), scores(high)
    if rack_y == 0.0:  # in the way: the lift and the carry are satisfied only above it
        assert lift_high > 0.8 > 0.3 > lift_low
        assert carry_high > 0.5 > 0.05 > carry_low
    else:  # 40 cm aside: as before, 5 cm up is a lift, and carried low the bowl arrives
        assert lift_low > 0.8 and carry_low > 0.5
        assert "max(max(" not in program.stages[1].source


def test_what_holds_the_target_is_not_in_the_way():
    """A drawer's cabinet stands round the drawer: the bowl goes in, not over the cabinet."""
    kps = [k if k.label != "wooden cabinet 1" else Keypoint(k.id, k.label, (0.19, 0.0, 1.02))
           for k in scene(0.40)]
    program = compile_instruction("put the bowl in the top drawer", kps, **LIBERO)
    assert "max(max(" not in program.stages[1].source
    # the same cabinet, standing between the bowl and the plate, is in the way
    kps = [k if k.label != "wooden cabinet 1" else Keypoint(k.id, k.label, (0.0, 0.15, 1.02))
           for k in scene(0.40)]
    program = compile_instruction("put the bowl on the plate", kps, **LIBERO)
    clear = 2 * 1.02 - TABLE_Z + CLEAR_M + 0.022  # its box's top, over its drawer's 1.09
    assert f"max(max(kp[2][2], 0.928) + 0.040, {clear:.3f})" in program.stages[1].source


def test_an_object_on_another_reaches_its_own_height_above_it():
    """A bowl standing on the cabinet: its box's bottom is the cabinet's top, not the table."""
    kps = scene(0.40) + [Keypoint(8, "akita black bowl 2", (0.25, 0.0, 1.16)),
                         Keypoint(9, "akita black bowl 2 point 1", (0.25, 0.03, 1.17))]
    s = Scene(kps, LIBERO["front"], LIBERO["ahead"])
    cabinet_top = 1.09  # its drawer's keypoint, the highest of the cabinet's points
    assert s.top(kps[8]) == pytest.approx(2 * 1.16 - cabinet_top)
    assert s.top(kps[4]) == pytest.approx(2 * 1.0475 - TABLE_Z)  # the rack stands on the table
