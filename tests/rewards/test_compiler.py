"""The offline compiler over many phrasings: the right stages, the right objects, and on hand-made
trajectories the right behaviour scoring higher than wrong ones."""

import re

import pytest
import torch

from vls.rewards.compiler import BEHIND_M, DIAGONAL, HOVER_M, CompileError, compile_instruction
from vls.rewards.program import Keypoint

SCENE = [
    Keypoint(0, "red cube", (-0.10, 0.60, 0.02)),
    Keypoint(1, "blue cube", (0.10, 0.60, 0.02)),
    Keypoint(2, "pink cube", (0.00, 0.72, 0.02)),
    Keypoint(3, "drawer handle", (0.25, 0.55, 0.08)),
    Keypoint(4, "drawer body", (0.25, 0.70, 0.08)),
    Keypoint(5, "button", (-0.25, 0.80, 0.10)),
    Keypoint(6, "switch", (0.30, 0.85, 0.20)),
    Keypoint(7, "window handle", (-0.30, 0.75, 0.25)),
    Keypoint(8, "plate", (0.00, 0.50, 0.00)),
    Keypoint(9, "bowl", (0.20, 0.45, 0.00)),
]

# instruction -> (stage names, the keypoint id the last stage's source is about)
CASES = {
    "lift the red cube": (["grasp", "lift"], 0),
    "pick up the blue block": (["grasp", "lift"], 1),
    "Raise the pink cube off the table": (["grasp", "lift"], 2),
    "grab the red one": (["grasp", "lift"], 0),
    "lift the cube left of the drawer handle": (["grasp", "lift"], 1),
    "lift the leftmost cube": (["grasp", "lift"], 0),
    "push the middle cube to the right": (["get behind", "push"], 2),  # x: red < pink < blue
    "pick up the cube nearest to the button": (["grasp", "lift"], 0),
    "push the red cube to the left": (["get behind", "push"], 0),
    "slide the blue block right": (["get behind", "push"], 1),
    "shove the pink cube forward": (["get behind", "push"], 2),
    "push the blue cube towards the robot": (["get behind", "push"], 1),
    "push the red cube to the plate": (["grasp", "push"], 8),
    "slide the pink block onto the bowl": (["grasp", "push"], 9),
    "put the red cube on the plate": (["grasp", "lift", "carry", "place"], 8),
    "place the blue block in the bowl": (["grasp", "lift", "carry", "place"], 9),
    "pick up the pink cube and put it on the plate": (["grasp", "lift", "carry", "place"], 8),
    "stack the red cube on the blue cube": (["grasp", "lift", "carry", "place"], 1),
    "take the blue cube and place it into the bowl": (["grasp", "lift", "carry", "place"], 9),
    "open the drawer": (["reach handle", "open"], None),
    "pull out the drawer": (["reach handle", "open"], None),
    "close the drawer": (["reach handle", "close"], None),
    "shut the drawer": (["reach handle", "close"], None),
    "push the drawer shut": (["reach handle", "close"], None),
    "press the button": (["reach button", "press"], 5),
    "push the red button": (["reach button", "press"], 5),
    "hit the button": (["reach button", "press"], 5),
    "flip the switch": (["over the switch", "behind the switch", "move up"], None),
    "turn on the light switch": (["over the switch", "behind the switch", "move up"], None),
    "turn off the switch": (["over the switch", "move down"], 6),
    "move the switch down": (["over the switch", "move down"], None),
    "slide the window to the left": (["reach handle", "slide left"], 7),
    "move the window right": (["reach handle", "slide right"], None),
    "reach the pink cube": (["reach"], 2),
    "touch the blue cube": (["reach"], 1),
    "go to the plate": (["reach"], 8),
    "move the gripper to the red cube": (["reach"], 0),
}


@pytest.mark.parametrize("instruction", sorted(CASES))
def test_stages_and_targets(instruction):
    names, target = CASES[instruction]
    program = compile_instruction(instruction, SCENE)
    assert [s.name for s in program.stages] == names
    if target is not None:
        assert f"kp[{target}]" in program.stages[-1].source
    grasping = {"grasp": "close", "place": "open"}
    assert [s.gripper for s in program.stages] == [grasping.get(n) for n in names]


def test_there_are_at_least_30_phrasings():
    assert len(CASES) >= 30


def path_to(xyz, start=(0.0, 0.45, 0.2), n=17):
    w = torch.linspace(0, 1, n)[:, None]
    return ((1 - w) * torch.tensor(start) + w * torch.tensor(xyz))[None]


def score(program, stage, path, grip=0.0):
    fn = program.stage_function(stage)
    return float(fn(path, program.keypoint_tensor(), torch.full((1, path.shape[1] - 1), grip)))


def held_score(program, stage, path, grip=1.0, held=0):
    """`score` with keypoint `held` in the hand (at the path's start), as tracking reports it."""
    kp = program.keypoint_tensor()
    kp[held] = path[0, 0]
    fn = program.stage_function(stage)
    g = grip if isinstance(grip, torch.Tensor) else torch.full((1, path.shape[1] - 1), grip)
    return float(fn(path, kp, g))


def above(p, h=0.1):
    return (p[0], p[1], p[2] + h)


def down_to(p, start=(0.0, 0.45, 0.2)):
    """From the start to 10 cm over p, then straight down onto p."""
    return torch.cat([path_to(above(p), start=start, n=9),
                      path_to(p, start=above(p), n=9)[:, 1:]], dim=1)


def shifted(p, dx=0.0, dy=0.0):
    return (p[0] + dx, p[1] + dy, p[2])


def test_right_object_beats_wrong_object():
    program = compile_instruction("lift the red cube", SCENE)
    red, blue = SCENE[0].xyz, SCENE[1].xyz
    assert score(program, 0, down_to(red)) > 0.5 > score(program, 0, down_to(blue))
    assert score(program, 1, path_to(above(red), start=red)) > score(
        program, 1, path_to(above(blue), start=blue))


def test_direction_and_parts_score_the_right_motion():
    left = compile_instruction("push the red cube to the left", SCENE)
    red = SCENE[0].xyz
    to_left = path_to(shifted(red, dx=-0.10), start=shifted(red, dx=0.06))
    to_right = path_to(shifted(red, dx=0.10), start=shifted(red, dx=-0.06))
    assert score(left, 1, to_left) > 0.5 > score(left, 1, to_right)
    opener = compile_instruction("open the drawer", SCENE)
    handle = SCENE[3].xyz
    pull = path_to(shifted(handle, dy=-0.15), start=handle)
    push = path_to(shifted(handle, dy=0.15), start=handle)
    assert score(opener, 1, pull) > 0.9 > 0.1 > score(opener, 1, push)
    closer = compile_instruction("close the drawer", SCENE)
    assert score(closer, 1, push) > 0.9 > 0.1 > score(closer, 1, pull)
    place = compile_instruction("put the red cube on the plate", SCENE)
    plate, bowl = SCENE[8].xyz, SCENE[9].xyz
    assert held_score(place, 3, path_to((plate[0], plate[1], 0.03))) > held_score(
        place, 3, path_to((bowl[0], bowl[1], 0.03)))



def test_a_pick_and_place_lifts_carries_over_the_target_at_any_height_and_releases_there():
    place = compile_instruction("put the red cube on the plate", SCENE)
    red, plate, bowl = SCENE[0].xyz, SCENE[8].xyz, SCENE[9].xyz
    up = path_to(above(red, 0.12), start=red)
    assert score(place, 1, up, grip=1.0) > 0.9  # lifted clear, still held
    # dragged: below the stage's reinforce threshold (0.6)
    assert score(place, 1, path_to(shifted(red, dx=0.1), start=red), grip=1.0) < 0.6
    for dz in (0.08, 0.12, 0.20):  # however high the policy carries it, over the plate
        assert held_score(place, 2, path_to(above(plate, dz), start=above(red))) > 0.9
    assert held_score(place, 2, path_to(above(bowl, 0.10), start=above(red))) < 0.5
    assert held_score(place, 2, path_to(above(plate, 0.08), start=above(red)), grip=-1.0) < 0.5
    down = path_to(above(plate, 0.03), start=above(plate, 0.15))  # 16 actions, 7.5 mm each
    there = torch.tensor([[1.0] * 14 + [-1.0] * 2])  # held shut until 4.5 cm over, then let go
    assert held_score(place, 3, down, grip=there) > held_score(place, 3, down, grip=1.0) + 0.1
    # let go 15 cm up, on the way down (the policy did, on LIBERO dev seed 1022)
    assert held_score(place, 3, down, grip=there) > held_score(place, 3, down, grip=-1.0) + 0.1
    # let go from 6-7.5 cm up, where LIBERO's goal policy opened over the plate and the bowl
    # bounced off it (dev seed 1020): worse than at the release spot (the window from 1 to 7 cm
    # before scored it 0.99 against 0.89)
    early = torch.tensor([[1.0] * 10 + [-1.0] * 6])
    assert held_score(place, 3, down, grip=there) > held_score(place, 3, down, grip=early) + 0.005


def test_the_lift_clears_where_the_object_starts_when_that_is_above_the_target():
    """A bowl in a raised drawer, 20 cm over the plate: held where it lies is not lifted
    (LIBERO dev seed 1020, where the lift passed at once and the carry dragged the bowl)."""
    high = (-0.10, 0.60, 0.20)
    scene = [Keypoint(k.id, k.label, high if k.id == 0 else k.xyz) for k in SCENE]
    place = compile_instruction("put the red cube on the plate", scene)
    assert score(place, 1, path_to(shifted(high, dx=0.01), start=high), grip=1.0) < 0.6
    assert score(place, 1, path_to(above(high, 0.11), start=high), grip=1.0) > 0.9


def test_carry_and_place_steer_the_held_object_not_the_hand():
    """The held object's path is the hand's shifted by where the object is against the hand
    now (its tracked keypoint): a cube held 5 cm beside the hand is brought over the plate."""
    side = (0.05, 0.0, 0.0)  # the cube hangs 5 cm to the hand's right
    scene = [Keypoint(k.id, k.label, tuple(a + b for a, b in zip(k.xyz, side, strict=True))
                      if k.id == 0 else k.xyz) for k in SCENE]
    place = compile_instruction("put the red cube on the plate", scene)
    plate = SCENE[8].xyz
    start = above(SCENE[0].xyz)  # the hand over the cube's old place ...
    hand_over = path_to(above(plate), start=start)
    object_over = path_to(above(shifted(plate, dx=-0.05)), start=start)
    kp = place.keypoint_tensor()
    kp[0] = torch.tensor(start) + torch.tensor(side)  # ... and the cube 5 cm beside it
    fn = place.stage_function(2)
    grip = torch.ones(1, hand_over.shape[1] - 1)
    assert float(fn(object_over, kp, grip)) > 0.9 and float(fn(hand_over, kp, grip)) < 0.75


@pytest.mark.parametrize("instruction, reason", [
    ("dance a jig", "Understood forms"),
    ("lift the cube", "ambiguous"),
    ("lift the green cube", "nothing in the scene matches"),
    ("lift the cube right of the switch", "no 'cube' is right of"),
    ("", "empty"),
])
def test_clear_errors(instruction, reason):
    with pytest.raises(CompileError, match=reason):
        compile_instruction(instruction, SCENE)


def test_missing_parts_are_named():
    cubes = SCENE[:3]
    with pytest.raises(CompileError, match="no drawer"):
        compile_instruction("open the drawer", cubes)
    with pytest.raises(CompileError, match="no button"):
        compile_instruction("press the button", cubes)


def score_with(program, stage, path, grip, keypoints=None):
    kp = program.keypoint_tensor() if keypoints is None else keypoints
    return float(program.stage_function(stage)(path, kp, grip))


def test_grasp_wants_open_fingers_down_to_the_cube_and_lift_wants_them_shut():
    program = compile_instruction("lift the red cube", SCENE)
    red = SCENE[0].xyz
    descent = down_to(red)  # 16 actions: 8 to 10 cm over the cube, 8 straight down
    fist = torch.ones(1, 16)  # closed all the way down: the fingers land on top of the cube
    open_then_close = torch.cat([-torch.ones(1, 15), torch.ones(1, 1)], dim=1)
    assert score_with(program, 0, descent, open_then_close) > score_with(
        program, 0, descent, fist) + 0.2
    up = path_to(above(red), start=red)
    assert score_with(program, 1, up, torch.ones(1, 16)) > score_with(
        program, 1, up, -torch.ones(1, 16)) + 0.3


def test_a_narrow_object_is_shut_on_at_its_keypoint_not_left_open():
    """The narrow grasp asks for the close where the hand is at the object: with the fingers
    open all the way down and at the cube it scores less than with a close at the bottom (the
    policy's close never came under a shifted layout); the close is not asked for on the way."""
    program = compile_instruction("lift the red cube", SCENE)
    red = SCENE[0].xyz
    descent = down_to(red)
    open_all = -torch.ones(1, 16)
    shut_at_bottom = torch.cat([-torch.ones(1, 13), torch.ones(1, 3)], dim=1)
    assert score_with(program, 0, descent, shut_at_bottom) > score_with(
        program, 0, descent, open_all) + 0.08
    hover = path_to(above(red), start=(0.0, 0.45, 0.2))  # never within 2 cm: not judged
    assert score_with(program, 0, hover, open_all) > score_with(
        program, 0, hover, torch.ones(1, 16))
    assert "gripper_shuts_there" in program.stages[0].source


def test_a_tall_object_is_grasped_near_its_top_a_short_one_at_its_keypoint():
    """A bottle's keypoint is the middle of the face the camera sees, 8 cm under its top (the
    grounded table of libero-goal dev seed 1021): the grasp point is raised to TOP_M under its
    highest surface point. A cube's top face is level with that point: no raise; a table
    without surface points (the oracle's) grasps at the keypoint."""
    bottle = [Keypoint(0, "wine bottle 1", (-0.088, -0.001, 0.980)),
              Keypoint(1, "wine bottle 1 point 1", (-0.100, -0.012, 0.981)),
              Keypoint(2, "wine bottle 1 point 2", (-0.090, 0.004, 1.057)),
              Keypoint(3, "wine rack 1", (0.039, -0.187, 1.049))]
    program = compile_instruction("put the wine bottle on the rack", bottle)
    assert "kp[0] + torch.tensor([0.000, 0.000, 0.052])" in program.stages[0].source
    kp = program.keypoint_tensor()
    top = kp[0] + torch.tensor([0.0, 0.0, 0.052])
    at_top, at_middle = (score_with(program, 0, down_to(tuple(p.tolist()), (0.0, 0.2, 1.25)),
                                    torch.cat([-torch.ones(1, 13), torch.ones(1, 3)], dim=1))
                         for p in (top, kp[0]))
    assert at_top > at_middle + 0.2  # the hand whose palm stops on the top scores there
    # ... and is come to over its top (CLEAR_M over it), not into its side (the orange juice
    # carton pushed over, libero-object dev seed 1020)
    assert "scale=0.02, clear=0.045)" in program.stages[0].source
    # and it is set down with its centre half its height (7.7 cm) over the target, not the
    # 4 cm of a bowl's: raised by 7.7 - 2.5 cm in the lift, carry and place
    names = [st.name for st in program.stages]
    place = program.stages[names.index("place")].source
    assert "kp[3] + torch.tensor([0.000, 0.000, 0.092])" in place  # the release point
    assert "height=0.102, ceiling=0.252" in program.stages[names.index("carry")].source
    cube = [Keypoint(0, "red cube", (0.0, 0.6, 0.02)),
            Keypoint(1, "red cube point 1", (0.01, 0.6, 0.045)),
            Keypoint(2, "plate", (0.2, 0.6, 0.0))]
    for table in (cube, [cube[0], Keypoint(1, "plate", (0.2, 0.6, 0.0))]):
        cube_program = compile_instruction("put the red cube on the plate", table)
        source = cube_program.stages[0].source
        assert "torch.tensor" not in source.split("approach_from_above")[1].split(",")[0]
        assert "clear=" not in source
        assert "torch.tensor([0.000, 0.000, 0.040])" in cube_program.stages[-1].source


def test_a_flat_object_is_shut_on_only_as_low_as_the_robot_s_pads_reach_its_side():
    """LIBERO's cream cheese is 1.8 cm tall (its top surface point 9 mm over its keypoint).
    With the Panda's pads (4 mm under its grip site to 12 mm over it) a hand shut 1.2 cm over
    the keypoint meets 3 mm of the box and holds nothing: where the suite gives `pad_below`,
    the fingers stay open, and are asked to shut, only within 5 mm of the keypoint's height;
    without it the zone is SHUT_M (2 cm), and a tall object's is unchanged."""
    cheese = [Keypoint(0, "cream cheese 1", (-0.42, 0.2, 0.909)),
              Keypoint(1, "cream cheese 1 point 1", (-0.40, 0.21, 0.918)),
              Keypoint(2, "akita black bowl 1", (-0.2, -0.05, 0.93))]
    instruction = "put the cream cheese in the bowl"
    panda = compile_instruction(instruction, cheese, pad_below=0.004)
    plain = compile_instruction(instruction, cheese)
    assert "height=0.005" in panda.stages[0].source
    assert "height=0.005" not in plain.stages[0].source
    kp = (-0.42, 0.2, 0.909)

    def down_and_stay(dz):  # down to dz over the keypoint, then 4 actions there
        p = down_to((kp[0], kp[1], kp[2] + dz))
        return torch.cat([p, p[:, -1:].repeat(1, 4, 1)], dim=1)

    shut, open_ = torch.cat([-torch.ones(1, 16), torch.ones(1, 4)], dim=1), -torch.ones(1, 20)
    high, low = down_and_stay(0.012), down_and_stay(0.002)
    # with the pads known: 2 mm over the keypoint the close is asked for; 12 mm over it, not
    assert score_with(panda, 0, low, shut) > score_with(panda, 0, low, open_) + 0.15
    assert abs(score_with(panda, 0, high, shut) - score_with(panda, 0, high, open_)) < 0.05
    # without them it is asked for 12 mm over it too
    assert score_with(plain, 0, high, shut) > score_with(plain, 0, high, open_) + 0.15
    bottle = [Keypoint(0, "wine bottle 1", (-0.088, -0.001, 0.980)),
              Keypoint(1, "wine bottle 1 point 1", (-0.090, 0.004, 1.057)),
              Keypoint(2, "wine rack 1", (0.039, -0.187, 1.049))]
    assert compile_instruction("put the wine bottle on the rack", bottle, pad_below=0.004
                               ).stages[0].source == compile_instruction(
        "put the wine bottle on the rack", bottle).stages[0].source


def test_the_carry_holds_the_object_over_the_target_but_not_far_above_it():
    program = compile_instruction("put the red cube on the plate", SCENE)
    carry = [s.name for s in program.stages].index("carry")
    kp = program.keypoint_tensor()
    plate = next(k.id for k in SCENE if k.label == "plate")
    # the hand holds the cube 12 cm up, 10 cm aside: the held path is the hand's
    start = (float(kp[plate][0]) + 0.10, float(kp[plate][1]), float(kp[plate][2]) + 0.12)

    def at(height):
        end = (float(kp[plate][0]), float(kp[plate][1]), float(kp[plate][2]) + height)
        return held_score(program, carry, path_to(end, start=start))
    assert at(0.10) > 0.9 and at(0.29) < at(0.10) - 0.3  # 29 cm up: the trace's bottle


def test_part_pushes_follow_the_moving_handle():
    """The slide and lever-down targets are made from the part's keypoint, which the controller
    renews every chunk: as the part moves the target moves with it."""
    slide = compile_instruction("slide the window to the left", SCENE)
    kp = slide.keypoint_tensor()
    moved = kp.clone()
    moved[7, 0] -= 0.05  # the window handle, 5 cm further left
    handle = SCENE[7].xyz
    onward = path_to(shifted(handle, dx=-0.11), start=shifted(handle, dx=-0.05))
    grip = torch.zeros(1, 16)
    assert score_with(slide, 1, onward, grip, moved) > 0.9 > 0.3 > score_with(
        slide, 1, onward, grip, kp)
    lever = compile_instruction("move the switch down", SCENE)
    tip = SCENE[6].xyz
    d = BEHIND_M * DIAGONAL  # down and towards the hinge at 45 degrees
    press = path_to((tip[0], tip[1] + d, tip[2] - d), start=above(tip, HOVER_M))
    assert score_with(lever, 1, press, grip) > 0.9
    sideways = path_to((tip[0] + 0.08, tip[1], tip[2] + HOVER_M), start=above(tip, HOVER_M))
    assert score_with(lever, 1, sideways, grip) < 0.2


# A LIBERO-spatial scene as grounding labels it (metres, LIBERO's world frame): which of two
# identical bowls is meant is said by its relation to the other objects
LIBERO = [
    Keypoint(0, "table", (0.0, 0.0, 0.45)),
    Keypoint(1, "akita black bowl 1", (-0.29, 0.24, 0.94)),  # beyond the ramekin
    Keypoint(2, "akita black bowl 2", (0.03, -0.28, 1.15)),  # on top of the cabinet
    Keypoint(3, "cookies 1", (0.07, 0.04, 0.91)),
    Keypoint(4, "glazed rim porcelain ramekin 1", (-0.20, 0.20, 0.92)),
    Keypoint(5, "plate 1", (0.09, 0.20, 0.91)),
    Keypoint(6, "wooden cabinet 1", (0.03, -0.21, 1.02)),
    Keypoint(7, "flat stove 1", (-0.32, -0.15, 0.92)),
]
BETWEEN = [*LIBERO[:1], Keypoint(1, "akita black bowl 1", (-0.06, 0.21, 0.92)), *LIBERO[2:]]
OVER_BOX = [*LIBERO[:2], Keypoint(2, "akita black bowl 2", (0.07, 0.05, 0.95)), *LIBERO[3:]]


@pytest.mark.parametrize("instruction, scene, bowl", [
    ("pick the akita black bowl between the plate and the ramekin and place it on the plate",
     BETWEEN, 1),
    ("pick the akita black bowl not between the plate and the ramekin and place it on the plate",
     BETWEEN, 2),
    # neither lies on the plate-ramekin line: the nearer to the segment is "between"
    ("pick the akita black bowl not between the plate and the ramekin and place it on the plate",
     LIBERO, 2),
    ("pick the akita black bowl on the top of the wooden cabinet and place it on the plate",
     LIBERO, 2),
    ("pick the akita black bowl on the cookies box and place it on the plate", OVER_BOX, 2),
    ("lift black bowl from cookie box and put it on plate", OVER_BOX, 2),  # singular, "from"
    ("pick the akita black bowl next to the ramekin and place it on the plate", LIBERO, 1),
    ("grab the black bowl beside the cookie box and set it on plate", OVER_BOX, 2),
    ("pick the akita black bowl from table center and place it on the plate", OVER_BOX, 2),
])
def test_libero_relations_pick_the_meant_bowl(instruction, scene, bowl):
    program = compile_instruction(instruction, scene)
    assert [s.name for s in program.stages] == ["grasp", "lift", "carry", "place"]
    assert f"kp[{bowl}]" in program.stages[0].source and "kp[5]" in program.stages[-1].source


def test_a_rim_grasp_takes_the_robot_s_closing_axis():
    text = "pick the akita black bowl next to the ramekin and place it on the plate"
    grasp = compile_instruction(text, LIBERO, closing_axis=(0.0, 1.0)).stages[0].source
    assert grasp.count("axis=torch.tensor([0.000, 1.000])") == 2  # the approach and the close
    assert "axis" not in compile_instruction(text, LIBERO).stages[0].source
    cube = compile_instruction("lift the red cube", SCENE, closing_axis=(1.0, 0.0))
    assert "axis" not in cube.stages[0].source  # a narrow object is taken at its centre
    for bad in ((0.0, 0.0), (1.0,), (float("nan"), 1.0)):
        with pytest.raises(CompileError, match="closing_axis"):
            compile_instruction(text, LIBERO, closing_axis=bad)


GOAL = [  # a libero-goal scene as grounding labels it: a cabinet's levels and a stove's knob
    Keypoint(0, "akita black bowl 1", (-0.10, 0.05, 0.93)),
    Keypoint(1, "cream cheese 1", (0.05, 0.12, 0.92)),
    Keypoint(2, "plate 1", (0.02, -0.05, 0.91)),
    Keypoint(3, "wooden cabinet 1", (-0.27, -0.27, 1.02)),
    *[Keypoint(4 + 2 * i + j, f"wooden cabinet 1 {level} drawer{' handle' * j}",
               (-0.27 + 0.007 * j, -0.26 + 0.10 * j, z)) for i, (level, z) in enumerate(
        (("top", 1.09), ("middle", 1.02), ("bottom", 0.95))) for j in (0, 1)],
    Keypoint(10, "flat stove 1", (-0.27, 0.21, 0.91)),
    Keypoint(11, "flat stove 1 knob", (-0.42, 0.21, 0.93)),
]


@pytest.mark.parametrize("instruction, handle", [
    ("open the middle layer of the drawer", 7),  # LIBERO-PRO's wording
    ("open the bottom drawer of the cabinet", 9),
    ("pull out the top drawer", 5),
])
def test_a_cabinet_s_drawer_is_opened_by_its_level(instruction, handle):
    program = compile_instruction(instruction, GOAL)
    assert [s.name for s in program.stages] == ["reach handle", "open"]
    assert f"kp[{handle}]" in program.stages[0].source
    # out of the cabinet's face: its drawers lie 1 cm in front of its centre (no surface
    # points, so no face line: `test_compiler_frame` has those)
    assert "0.000, 1.000" in program.stages[1].source
    assert "-0.000, -1.000" in compile_instruction("close the top drawer", GOAL).stages[1].source
    with pytest.raises(CompileError, match="which drawer"):
        compile_instruction("open the drawer", GOAL)


def test_open_a_drawer_and_put_something_inside():
    program = compile_instruction("open the top layer of the drawer and put the bowl inside", GOAL)
    assert [s.name for s in program.stages] == ["reach handle", "open", "grasp", "lift", "carry",
                                                "place"]
    assert "kp[5]" in program.stages[0].source  # the top drawer's handle ...
    assert "kp[0]" in program.stages[2].source and "kp[4]" in program.stages[-1].source  # ... in it
    assert [s.gripper for s in program.stages] == [None, None, "close", None, None, "open"]


def test_turning_the_stove_pushes_its_knob_round():
    for text, word, angle in (("turn on the stove", "on", "angle=1.0"),
                              ("turn off the stove", "off", "angle=-1.0"),
                              ("switch the stove on", "on", "angle=1.0")):
        program = compile_instruction(text, GOAL)
        assert [s.name for s in program.stages] == ["beside the knob", f"turn {word}"]
        assert all("kp[11]" in s.source and "gripper_held_closed" in s.source
                   for s in program.stages)
        assert "inner=0.020" in program.stages[0].source  # beside the axis, not on it
        assert "sweep_about" in program.stages[1].source and angle in program.stages[1].source
    # the programs run: beside the knob from above scores, a counterclockwise sweep turns it on
    on = compile_instruction("turn on the stove", GOAL)
    knob = torch.tensor(GOAL[11].xyz)
    a = torch.linspace(0.0, 1.0, 9)
    sweep = torch.stack([knob[0] + 0.03 * torch.cos(a), knob[1] + 0.03 * torch.sin(a),
                         torch.full_like(a, float(knob[2]) + 0.01)], dim=-1)[None]
    closed = torch.ones(1, 8)
    kps = torch.tensor([k.xyz for k in GOAL])
    turn = on.stage_function(1)
    assert turn(sweep, kps, closed) > 0.9 > 0.55 > turn(sweep.flip(1), kps, closed)  # the floor
    assert turn(sweep, kps, -closed) < 0.1  # open fingers would straddle the bar
    beside = torch.tensor([[*(knob[:2] + torch.tensor([0.0, 0.03])), knob[2] + 0.05],
                           [*(knob[:2] + torch.tensor([0.0, 0.03])), knob[2] + 0.01]])
    down = torch.lerp(beside[0], beside[1], torch.linspace(0, 1, 9)[:, None])[None]
    above_the_axis = down - torch.tensor([0.0, 0.03, 0.0])
    # and not hovering just outside the ring, 5 cm up, where approach_from_above alone scores
    # 0.83 (the stage passed so on dev seed 1020)
    hovering = (knob + torch.tensor([0.0, 0.045, 0.05])).repeat(1, 9, 1)
    stage = on.stage_function(0)
    assert stage(down, kps, closed) > 0.8
    assert stage(above_the_axis, kps, closed) < 0.8 and stage(hovering, kps, closed) < 0.8
    # out beyond the dial's edge the hand is asked over it, not down beside it: low there, it
    # stood against the dial 6.6 cm out for 10-20 chunks (dev seeds 1020-1021)
    out_low = (knob + torch.tensor([-0.066, 0.0, 0.005])).repeat(1, 9, 1)
    out_high = (knob + torch.tensor([-0.066, 0.0, 0.05])).repeat(1, 9, 1)
    assert stage(out_high, kps, closed) > stage(out_low, kps, closed)
    with pytest.raises(CompileError, match="no stove knob"):
        compile_instruction("turn on the stove", GOAL[:11])


def test_relations_without_a_candidate_are_clear_errors():
    with pytest.raises(CompileError, match="nothing but"):
        compile_instruction("pick the plate between the plate and the ramekin and place it on "
                            "the stove", LIBERO)
    with pytest.raises(CompileError, match="ambiguous"):
        compile_instruction("pick the akita black bowl and place it on the plate", LIBERO)


def test_a_bowl_is_grasped_anywhere_on_its_rim_a_cube_at_its_centre():
    program = compile_instruction("pick the akita black bowl between the plate and the ramekin "
                                  "and place it on the plate", BETWEEN)
    bowl = BETWEEN[1].xyz
    rim = (bowl[0] + 0.045, bowl[1], bowl[2])  # the policy's own grasp: a finger inside the rim
    far = (bowl[0] + 0.12, bowl[1], bowl[2])
    hand = (0.0, 0.0, 1.15)  # where LIBERO's hand starts, above the table (z = 0.9)
    on_rim, off = (score(program, 0, down_to(p, start=hand)) for p in (rim, far))
    assert on_rim > 0.75 and on_rim - off > 0.25
    # the fingers are held open until the hand is down at the rim: a hand 3 cm over the rim's
    # outer edge is still asked to be open (free to close there, the goal policy pinched the
    # rim's lip 4 cm over the bowl's centre and the bowl slipped out in the lift, goal dev seed
    # 1020; held open, it closed 0.5 cm over the centre and held)
    free = float(re.search(
        r"gripper_open_until_near\(traj, grip, kp\[1\], radius=([0-9.]+), keep=False\)",
        program.stages[0].source).group(1))
    assert free < (0.06 ** 2 + 0.03 ** 2) ** 0.5
    # a rim's close is judged per action, not kept from one spot to anywhere after it
    assert "keep=False" in program.stages[0].source.split("gripper_shuts_there(")[1]
    cube = compile_instruction("pick up the red cube and put it on the plate", SCENE)
    red = SCENE[0].xyz
    beside = score(cube, 0, down_to((red[0] + 0.045, red[1], red[2])))
    assert beside < 0.5 < score(cube, 0, down_to(red))  # 4.5 cm off a cube is a miss
    assert "inner" not in cube.stages[0].source  # no rim: the cube's centre


# Words of the held-out phrasings (the tabletop `instruction` perturbation) that no training
# template of any suite uses, and that the compiler may still know, each for a reason of its own
GENERIC = {"a", "in", "into", "towards", "back",  # articles, prepositions, directions
           "grab", "flip", "get",  # "grab" = pick up; "flip" a switch (CALVIN's); "get behind"
           "sliding"}  # CALVIN's "sliding door"


def test_the_compiler_knows_no_word_only_the_held_out_phrasings_use():
    """The protocol (issue 20): the compiler is frozen against the benchmark. Every word of its
    string literals (patterns, synonyms, stop words) that only the held-out phrasings use is a
    phrasing taken from the test set ("yank", "hoist", "pane", "-wards", "one", "nudge")."""
    import ast
    import re
    from pathlib import Path

    import vls.rewards.compiler as compiler
    from vls.envs.metaworld import TASKS as MW
    from vls.envs.tabletop.tasks import TASKS

    def words(texts):
        return {w for t in texts for w in re.findall(r"[a-z]+", t.lower())}

    train = words(p for t in [*TASKS.values(), *MW.values()] for p in t.instructions)
    held_out_only = words(p for t in TASKS.values() for p in t.held_out) - train
    tree = ast.parse(Path(compiler.__file__).read_text())
    messages = {id(v) for n in ast.walk(tree) if isinstance(n, ast.JoinedStr) for v in n.values}
    messages |= {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Expr)}  # docstrings
    literals = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
                and isinstance(n.value, str) and id(n) not in messages]
    known = {w for t in literals for w in re.findall(r"[a-z_]+", t.lower())}
    assert {"yank", "hoist", "pane", "nudge"} <= held_out_only  # the check sees them
    assert held_out_only & known <= GENERIC, sorted(held_out_only & known - GENERIC)


# Meta-World's drawer as grounding sees it (dev seed 1000's table, rounded): the handle's centre,
# its surface points (the front bar 3.4 cm before the centre), the drawer's face at y 0.80
MW_DRAWER = [
    Keypoint(0, "drawer body", (0.364, 0.802, 0.091)),
    Keypoint(1, "drawer body point 1", (0.267, 0.800, 0.060)),
    Keypoint(2, "drawer body point 2", (0.370, 0.801, 0.149)),
    Keypoint(3, "drawer handle", (0.363, 0.766, 0.093)),
    Keypoint(4, "drawer handle point 1", (0.319, 0.752, 0.096)),
    Keypoint(5, "drawer handle point 2", (0.347, 0.732, 0.091)),
    Keypoint(6, "drawer handle point 3", (0.419, 0.779, 0.096)),
]


def test_a_hooked_handle_is_reached_at_its_front_bar_along_the_pull_where_the_suite_says_so():
    handle = MW_DRAWER[3].xyz
    bar = (handle[0], 0.732, handle[2])  # the front-most grounded point along the pull (-y)
    from_front = torch.cat([path_to((bar[0], bar[1] - 0.10, bar[2]), n=9),
                            path_to(bar, start=(bar[0], bar[1] - 0.10, bar[2]), n=9)[:, 1:]], 1)
    from_side = path_to(bar, start=(bar[0] + 0.25, bar[1] + 0.01, bar[2]))  # along the face
    to_centre = torch.cat([path_to((handle[0], 0.66, handle[2]), n=9),
                           path_to(handle, start=(handle[0], 0.66, handle[2]), n=9)[:, 1:]], 1)
    hooked = compile_instruction("open the drawer", MW_DRAWER, hook_front=True)
    assert score(hooked, 0, from_front) > 0.8
    assert score(hooked, 0, from_front) > score(hooked, 0, from_side) + 0.2
    assert score(hooked, 0, from_front) > score(hooked, 0, to_centre) + 0.2
    # without it (the tabletop's handle, hooked behind its centre): the grounded centre
    plain = compile_instruction("open the drawer", MW_DRAWER)
    assert score(plain, 0, to_centre) > score(plain, 0, from_front) + 0.2
    # the suites' frames: Meta-World hooks at the front bar, the tabletop and LIBERO do not
    from vls.envs.suites import get_suite

    assert get_suite("metaworld").compiler_frame()["hook_front"] is True
    assert get_suite("tabletop").compiler_frame()["hook_front"] is False


def test_a_door_is_pulled_by_its_tracked_handle_not_along_a_fixed_line():
    handle = (0.05, 0.70, 0.15)  # Meta-World's door handle, grounded; the door swings to -x
    kps = [Keypoint(0, "door handle", handle)]
    program = compile_instruction("open the door", kps)
    far = (handle[0] + 0.05, handle[1], handle[2])  # reached 5 cm behind it, against the pull
    assert score(program, 0, path_to(far, start=(-0.25, 0.6, 0.25))) > 0.9
    # the pull ends just beyond the handle, at its height: the hand that went 10 cm along -x
    # and rose 8 cm off the handle (dev seed 1000) scores low, and it once scored 1
    beyond = (handle[0] - 0.06, handle[1], handle[2])
    assert score(program, 1, path_to(beyond, start=far)) > 0.9
    rose_off = path_to((far[0] - 0.10, far[1], far[2] + 0.08), start=far)
    assert score(program, 1, rose_off) < 0.3
    # as the door swings the tracked handle moves on its arc (here 6 cm towards the robot):
    # the target goes with it
    swung = torch.tensor([[handle[0] - 0.02, handle[1] - 0.06, handle[2]]])
    on_arc = path_to((handle[0] - 0.08, handle[1] - 0.06, handle[2]), start=far)
    grip = torch.zeros((1, 16))
    assert score_with(program, 1, on_arc, grip, swung) > 0.9
    assert score_with(program, 1, path_to(beyond, start=far), grip, swung) < 0.4
