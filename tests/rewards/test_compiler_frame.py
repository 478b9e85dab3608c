"""The compiler's direction words in a suite's frame, and places beside an object."""

import math

import pytest
import torch

from vls.envs.suites import get_suite
from vls.rewards.compiler import GAP_M, CompileError, compile_instruction, directions
from vls.rewards.program import Keypoint

# LIBERO's frame: the robot's base at x = -0.66 faces +x, the agentview camera at x = +0.66
# looks back at it (front +x, ahead +x)
LIBERO = {"front": (1.0, 0.0), "ahead": (1.0, 0.0)}


def test_the_default_frame_is_meta_world_s_and_libero_s_is_the_views():
    mw = directions()
    assert mw["left"] == (-1.0, 0.0, 0.0) and mw["right"] == (1.0, 0.0, 0.0)
    assert mw["forward"] == (0.0, 1.0, 0.0) and mw["toward"] == (0.0, -1.0, 0.0)
    assert mw["front"] == (0.0, -1.0, 0.0)
    lib = directions(**LIBERO)
    # the camera looks along -x: its right hand is +y; the robot reaches along +x
    assert lib["right"] == pytest.approx((0.0, 1.0, 0.0))
    assert lib["left"] == pytest.approx((0.0, -1.0, 0.0))
    assert lib["front"] == pytest.approx((1.0, 0.0, 0.0))
    assert lib["toward"] == pytest.approx((-1.0, 0.0, 0.0))
    assert get_suite("libero-goal").compiler_frame() == {
        "closing_axis": (0.0, 1.0), "front": (1.0, 0.0), "ahead": (1.0, 0.0),
        "grasp_handles": True, "hook_front": False, "pad_below": 0.004}
    assert get_suite("metaworld").compiler_frame()["grasp_handles"] is False
    for bad in ({"front": (0, 0)}, {"ahead": (1.0, float("nan"))}, {"closing_axis": (0, 0, 1)}):
        with pytest.raises(CompileError, match=next(iter(bad))):
            compile_instruction("reach the cube", [Keypoint(0, "cube", (0, 0, 0))], **bad)


def test_relations_and_pushes_read_the_suite_s_frame():
    table = [Keypoint(0, "plate", (0.0, 0.0, 0.9)),
             Keypoint(1, "bowl", (0.15, 0.0, 0.92)),   # the camera's side of the plate
             Keypoint(2, "bowl", (0.0, -0.15, 0.92))]  # the robot's side in Meta-World's frame
    ins = "pick up the bowl in front of the plate and put it on the plate"
    for frame, meant in (({}, 2), (LIBERO, 1)):
        program = compile_instruction(ins, table, **frame)
        assert f"kp[{meant}]" in program.stages[0].source
    cube = [Keypoint(0, "red cube", (0.0, 0.0, 0.9))]
    for frame, end in (({}, (-0.1, 0.0)), (LIBERO, (0.0, -0.1))):
        program = compile_instruction("push the red cube left", cube, **frame)
        push = program.stage_function(1)
        kp = program.keypoint_tensor()
        w = torch.linspace(0, 1, 17)[:, None]
        paths = [((1 - w) * kp[0] + w * (kp[0] + torch.tensor([*e, 0.0])))[None]
                 for e in (end, (-end[0], -end[1]))]
        good, bad = (float(push(p, kp)) for p in paths)
        assert good > 0.5 > bad


def stove_and_plate():
    """The grounded table of libero-goal dev seed 1021, cut to the plate and the stove."""
    return [Keypoint(0, "plate 1", (0.053, -0.020, 0.913)),
            Keypoint(1, "plate 1 point 1", (0.002, -0.009, 0.910)),
            Keypoint(2, "plate 1 point 2", (0.111, -0.036, 0.913)),
            Keypoint(3, "flat stove 1", (-0.267, 0.211, 0.917)),
            Keypoint(4, "flat stove 1 point 1", (-0.288, 0.149, 0.925)),
            Keypoint(5, "flat stove 1 point 2", (-0.195, 0.196, 0.925))]


def test_a_plate_pushed_to_the_front_of_the_stove_is_carried_there_by_its_rim():
    """A plate is taken by its rim and set down on the table in front of the stove (the
    camera's side, LIBERO's +x): its edge GAP_M clear of the stove's farthest surface point."""
    program = compile_instruction("push the plate to the front of the stove", stove_and_plate(),
                                  closing_axis=(0.0, 1.0), **LIBERO)
    assert [s.name for s in program.stages] == ["grasp", "lift", "carry", "place"]
    assert "radius=0.090" in program.stages[0].source  # the plate's rim
    # 7.2 cm (the stove's reach towards the camera) + the gap + the plate's 9 cm radius
    off = 0.072 + GAP_M + 0.09
    spot = torch.tensor([-0.267 + off, 0.211, 0.913])
    kp = program.keypoint_tensor()
    place = program.stage_function(3)

    def scored(end):
        w = torch.linspace(0, 1, 9)[:, None]
        hand = ((1 - w) * (end + torch.tensor([0, 0, 0.08])) + w * end)[None]
        held = kp.clone()
        held[0] = hand[0, 0]  # the tracked plate starts in the hand
        grip = torch.cat([torch.ones(1, 5), -torch.ones(1, 3)], dim=1)  # let go at the end
        return float(place(hand, held, grip))

    there = scored(spot + torch.tensor([0, 0, 0.03]))
    on_the_stove = scored(torch.tensor([-0.267, 0.211, 0.95]))
    behind_it = scored(spot + torch.tensor([-2 * off, 0, 0.03]))
    assert there > 0.6 > 4 * max(on_the_stove, behind_it)
    # Meta-World's frame puts the front on the robot's side (-y) instead
    mw = compile_instruction("push the plate to the front of the stove", stove_and_plate())
    assert "torch.tensor([0.000, -0.1" in mw.stages[2].source


def test_a_narrow_object_pushed_beside_a_target_is_brought_there():
    table = [Keypoint(k.id - 3, k.label, k.xyz) for k in stove_and_plate()[3:]] + [
        Keypoint(3, "cream cheese 1", (-0.05, 0.11, 0.91))]
    program = compile_instruction("push the cream cheese to the front of the stove", table,
                                  **LIBERO)
    assert [s.name for s in program.stages] == ["grasp", "push"]
    # the cheese's half size without surface points: 5 cm
    assert "(kp[0] + torch.tensor([0.142, 0.000, -0.007]))" in program.stages[1].source


CABINET = [Keypoint(0, "akita black bowl 1", (-0.10, 0.05, 0.93)),
           Keypoint(1, "wooden cabinet 1 top drawer", (-0.27, -0.27, 1.09)),
           Keypoint(2, "wooden cabinet 1 top drawer handle", (-0.17, -0.27, 1.09))]


def test_a_robot_that_grasps_handles_closes_on_the_drawer_s_and_pulls_it_out():
    """With `grasp_handles` the drawer opens by a close at its handle (a gripper event, not
    the planned chunk's reward, ends the stage) and a pull, fingers shut, along body -> handle
    (no cabinet in this table): to its stop (OPEN_FULL_M out) when opening it is the task, OPEN_M
    when something goes in next; the hand that let go of the handle, or stopped short, scores
    low."""
    from vls.rewards.compiler import OPEN_FULL_M, OPEN_M

    program = compile_instruction("open the top drawer", CABINET, grasp_handles=True)
    assert [s.name for s in program.stages] == ["grasp", "open"]
    assert [s.gripper for s in program.stages] == ["close", None]
    from vls.rewards.compiler import HANDLE_M

    # from the handle's front, the way it pulls out, round the bar's middle behind its face
    assert (f"approach_along(traj, (kp[2] - torch.tensor([{HANDLE_M:.3f}, 0.000, 0.000])), "
            "torch.tensor([1.000, 0.000, 0.000])") in program.stages[0].source
    kp = program.keypoint_tensor()
    pull = program.stage_function(1)
    handle = kp[2] - torch.tensor([HANDLE_M, 0.0, 0.0])  # the bar's middle, where it is held
    w = torch.linspace(0, 1, 9)[:, None]

    def scored(fn, end, grip):
        return float(fn(((1 - w) * handle + w * end)[None], kp, torch.full((1, 8), grip)))

    out = handle + torch.tensor([OPEN_FULL_M, 0.0, 0.0])
    assert scored(pull, out, 1.0) > 0.8
    assert scored(pull, out, -1.0) < 0.3  # let go
    for short in (OPEN_FULL_M / 3, OPEN_M):  # short of its stop: a bowl's width is not open
        assert scored(pull, handle + torch.tensor([short, 0.0, 0.0]), 1.0) < 0.5
    both = compile_instruction("open the top drawer and put the bowl inside", CABINET,
                               grasp_handles=True)
    assert [s.name for s in both.stages] == ["grasp", "open", "grasp", "lift", "carry", "place"]
    room = both.stage_function(1)  # opened for the bowl: a bowl's width out
    assert scored(room, handle + torch.tensor([OPEN_M, 0.0, 0.0]), 1.0) > 0.8
    assert scored(room, out, 1.0) < 0.5
    # without it (Meta-World's arm hooks its handle) the program is as before
    hooked = compile_instruction("open the top drawer", CABINET)
    assert [s.name for s in hooked.stages] == ["reach handle", "open"]


def cabinet(angle: float, open_top: bool = False) -> list[Keypoint]:
    """A cabinet as grounding lists it, turned by `angle` (radians) about z: its drawers slide
    out along (-sin, cos). Each drawer's keypoint and surface points are the centres of what
    the camera sees: spread along a shut drawer's face, and, for an open one, over its inside
    too; the handles' keypoints sit off the faces' middles (the views' bias)."""
    c, s = math.cos(angle), math.sin(angle)

    def at(u: float, v: float, z: float) -> tuple[float, float, float]:  # u: along the face
        return (0.05 + c * u - s * v, -0.25 + s * u + c * v, z)

    kps = [Keypoint(0, "akita black bowl 1", (-0.10, 0.05, 0.93)),
           Keypoint(1, "wooden cabinet 1", at(0.0, 0.0, 1.02))]
    for level, z in (("top", 1.09), ("middle", 1.02), ("bottom", 0.95)):
        out = 0.10 if open_top and level == "top" else 0.0
        face = [(-0.04, 0.09), (0.0, 0.09), (0.05, 0.09)]
        if out:  # its inside shows: points deep in it, across the face's line
            face = [(-0.03, 0.09 + out), (0.04, 0.05 + out), (0.0, 0.12 + out)]
        n = len(kps)
        kps.append(Keypoint(n, f"wooden cabinet 1 {level} drawer", at(0.005, 0.09 + out, z)))
        kps += [Keypoint(n + 1 + i, f"wooden cabinet 1 {level} drawer point {i + 1}",
                         at(u, v, z)) for i, (u, v) in enumerate(face)]
        kps.append(Keypoint(len(kps), f"wooden cabinet 1 {level} drawer handle",
                            at(0.03, 0.10 + out, z)))
    return kps


@pytest.mark.parametrize("angle", [0.0, 0.45, -0.3])
@pytest.mark.parametrize("open_top", [False, True])
def test_a_drawer_is_pulled_out_of_its_cabinet_s_face(angle, open_top):
    """Out at right angles to the line the shut drawers' faces lie on, whatever the handles'
    keypoints say (theirs, body -> handle, is 68 degrees off here); an open drawer's inside is
    left out of the line. Without the cabinet in the table: body -> handle, as before."""
    from vls.rewards.scene import Scene

    table = cabinet(angle, open_top)
    scene = Scene(table)
    want = (-math.sin(angle), math.cos(angle))
    for level in ("top", "middle", "bottom"):
        handle = scene.find(f"{level} drawer handle")
        d = scene.pull_direction(scene.find(f"{level} drawer"), handle, (0.0, 1.0, 0.0))
        assert d[0] * want[0] + d[1] * want[1] > math.cos(math.radians(1))
        assert d[2] == 0.0
    program = compile_instruction("open the middle drawer", table, grasp_handles=True)
    axis = f"{want[0]:.3f}, {want[1]:.3f}".replace("-0.000", "0.000")
    assert axis in program.stages[0].source.replace("-0.000", "0.000")  # its approach
    # no cabinet: the drawer's body -> handle
    alone = [k for k in table if k.label != "wooden cabinet 1"]
    scene = Scene(alone)
    body, handle = scene.find("middle drawer"), scene.find("middle drawer handle")
    d = scene.pull_direction(body, handle, (0.0, 1.0, 0.0))
    raw = [h - b for h, b in zip(handle.xyz[:2], body.xyz[:2], strict=True)]
    n = math.hypot(*raw)
    assert d[:2] == pytest.approx((raw[0] / n, raw[1] / n))
