"""The LIBERO experts' geometry, on tiny MuJoCo scenes (no LIBERO install needed): the height a
carry must clear on its way, and the room the hand has on its way down to a grasp."""

from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from vls.envs.libero.experts import RIM_SLIDES, Expert, _rz
from vls.envs.libero.scene import Scene

BOWL = '<body name="bowl" pos="0 0 0.925"><geom type="cylinder" size="0.054 0.025"/></body>'


def expert(boxes: dict[str, tuple[tuple[float, ...], ...]], after_fixture: bool = False
           ) -> Expert:
    """An expert over a scene of the bowl (centre (0, 0), top at 0.95 m) and fixed boxes
    {name: (centre, half sizes[, yaw in degrees])}, without LIBERO: only what its geometry
    reads."""
    bodies = "".join(f'<body name="{n}" pos="{" ".join(map(str, b[0]))}" '
                     f'euler="0 0 {b[2] if len(b) > 2 else 0}">'
                     f'<geom type="box" size="{" ".join(map(str, b[1]))}"/></body>'
                     for n, b in boxes.items())
    m = mujoco.MjModel.from_xml_string(
        f'<mujoco><worldbody><site name="eef"/>{BOWL}{bodies}</worldbody></mujoco>')
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    raw = SimpleNamespace(objects_dict={"bowl": SimpleNamespace(root_body="bowl")},
                          fixtures_dict={n: SimpleNamespace(root_body=n) for n in boxes},
                          object_sites_dict={}, robots=[SimpleNamespace(eef_site_id=0)])
    env = SimpleNamespace(model=m, data=d, raw=raw)
    ex = Expert.__new__(Expert)  # skip the plan: these tests call the geometry directly
    ex.env, ex.scene, ex.after_fixture = env, Scene(env), after_fixture
    return ex


def test_a_carry_clears_what_stands_on_its_way_and_only_that():
    rack = ((0.15, 0.0, 1.0), (0.02, 0.1, 0.02))  # a rack across the path, its top at 1.02 m
    start, stop = np.zeros(2), np.array([0.3, 0.0])
    assert expert({"rack": rack})._path_top("bowl", start, stop, 0.07, cap=1.3) \
        == pytest.approx(1.02)
    aside = ((0.15, 0.3, 1.0), (0.02, 0.1, 0.02))  # 10 cm beside the path: 3 cm beyond reach
    assert expert({"rack": aside})._path_top("bowl", start, stop, 0.07, cap=1.3) == -np.inf
    # a wall too tall to carry over is left to the planner's other checks
    assert expert({"rack": rack})._path_top("bowl", start, stop, 0.07, cap=1.0) == -np.inf
    # a panel turned 45 degrees: its bounding box comes 5 cm from a short path, the panel
    # itself no nearer than 7.8 cm
    panel = ((0.0, 0.16, 1.0), (0.15, 0.005, 0.02), -45)
    short = np.array([0.05, 0.0])
    assert expert({"panel": panel})._path_top("bowl", start, short, 0.07, cap=1.3) == -np.inf
    assert expert({"panel": panel})._path_top("bowl", start, short, 0.09, cap=1.3) \
        == pytest.approx(1.02, abs=0.01)


def test_the_hand_comes_down_beside_an_overhang_and_never_puts_its_wrist_under_it():
    grasp, closing = np.array([0.0, 0.0, 0.93]), np.array([0.0, 1.0])
    # an open drawer's bottom, 16 cm over the grasp, over the far end of the hand's 20 cm
    # body (closing along y) on the -x side: coming straight down, the body hits it
    drawer = ((-0.15, 0.175, 1.095), (0.15, 0.125, 0.005))
    room, off = expert({"drawer": drawer}, after_fixture=True)._room_above(
        grasp, closing, "bowl", RIM_SLIDES)
    assert room > 0 and off == pytest.approx([0.04, 0.0])  # down 4 cm to +x, slide in
    straight, _ = expert({"drawer": drawer}, after_fixture=True)._room_above(
        grasp, closing, "bowl")
    assert straight < 0
    # a shelf 24 cm over the grasp, above the hovering hand (its top 15 cm up) but where the
    # wrist would be at the grasp: no slide helps
    shelf = ((0.0, 0.0, 1.17), (0.02, 0.02, 0.005))
    room, _ = expert({"shelf": shelf}, after_fixture=True)._room_above(
        grasp, closing, "bowl", RIM_SLIDES)
    assert room < 0


def test_without_a_drawer_the_way_down_must_have_room_for_the_arms_sway():
    grasp, closing = np.array([0.0, 0.0, 0.93]), np.array([0.0, 1.0])
    free, off = expert({})._room_above(grasp, closing, "bowl")
    assert free > 0.1 and not off.any()
    # a rack's panel under the far end of the hand's body, 5 mm below it when the hand is 5 cm
    # over the grasp: room to stand, not to come down swaying
    panel = ((0.0, 0.175, 1.005), (0.1, 0.125, 0.01))
    room, _ = expert({"panel": panel})._room_above(grasp, closing, "bowl")
    assert room == pytest.approx(-0.005, abs=1e-6)


def test_the_way_down_to_a_grasp_goes_high_first_past_a_tall_neighbour_and_only_then():
    # the hand 30 cm over the table 30 cm from the bowl, coming to 10 cm over its top (1.05 m);
    # a bottle 4 cm beside the straight way, its top at 1.08 m: the way is blocked
    hand, above = np.array([-0.3, 0.0, 1.2]), np.array([0.0, 0.0, 1.05])
    bottle = ((-0.12, 0.065, 0.99), (0.025, 0.025, 0.09))
    assert expert({"bottle": bottle})._way_blocked("bowl", hand, above)
    # a short box there (top 0.95 m, under the way's end), or the bottle 12 cm aside: it is not
    short = ((-0.12, 0.065, 0.93), (0.025, 0.025, 0.02))
    aside = ((-0.12, 0.145, 0.99), (0.025, 0.025, 0.09))
    assert not expert({"box": short})._way_blocked("bowl", hand, above)
    assert not expert({"bottle": aside})._way_blocked("bowl", hand, above)
    assert not expert({})._way_blocked("bowl", hand, above)


def test_a_carry_leaves_its_support_at_the_supports_height_and_only_then_comes_down():
    # the bowl (bottom 0.9 m) on a cabinet's top: a box under it, its top at 0.9 m, reaching
    # 10 cm beyond the bowl on +x; a shelf (the plate's side) well away and lower
    cabinet = ((0.05, 0.0, 0.85), (0.15, 0.1, 0.05))
    ex = expert({"cabinet": cabinet})
    assert ex._support("bowl") == ("cabinet",)
    # carried to +x: the footprint (5.4 cm radius, 3 cm to spare) is off the box once its
    # centre is past 0.2 + 0.084 m
    off = ex._leave_support("bowl", ("cabinet",), np.array([0.5, 0.0]))
    assert off[0] == pytest.approx(0.3, abs=0.011) and off[1] == pytest.approx(0.0)
    # to -x the edge is nearer: 0.1 + 0.084
    back = ex._leave_support("bowl", ("cabinet",), np.array([-0.5, 0.0]))
    assert back[0] == pytest.approx(-0.2, abs=0.011)
    # a place on the support itself never leaves it; a bowl on the floor has no support
    assert ex._leave_support("bowl", ("cabinet",), np.array([0.05, 0.05])) is None
    assert expert({"shelf": ((0.5, 0.5, 0.5), (0.1, 0.1, 0.1))})._support("bowl") == ()
    # what the carry must clear leaving the support out: only the rest of the way
    rack = ((0.4, 0.0, 0.9), (0.02, 0.1, 0.02))
    ex = expert({"cabinet": cabinet, "rack": rack})
    assert ex._path_top("bowl", np.zeros(2), np.array([0.6, 0.0]), 0.07, cap=1.3,
                        skip=("cabinet",)) == pytest.approx(0.92)


class _Plant:
    """A grip site that moves 60 % of what an action asks (x 5 cm a unit) and is pushed back up
    1 cm a step: an arm far out and high whose OSC leaves a steady error above its target (or,
    with `touching`, a hand held up by an object)."""

    def __init__(self, touching: bool = False) -> None:
        self.p, self.touching = np.array([0.0, 0.0, 1.0]), touching

    def hand(self) -> np.ndarray:
        return self.p.copy()

    def hand_rot(self) -> np.ndarray:
        return np.diag([1.0, -1.0, -1.0])

    def hand_touches(self) -> bool:
        return self.touching

    def apply(self, a: np.ndarray) -> None:
        self.p = self.p + 0.6 * 0.05 * a[:3] + np.array([0.0, 0.0, 0.01])


@pytest.mark.parametrize("integral, touching", [(False, False), (True, False), (True, True)])
def test_an_integral_move_closes_the_steady_error_a_capped_proportional_one_leaves(
        integral, touching):
    # and only where the hand touches nothing: pushing on an object slides the hand off it
    ex = Expert.__new__(Expert)
    ex.scene, ex.yaw, ex.grip, ex.lean = _Plant(touching), 0.0, -1.0, None
    ex.down = ex.scene.hand_rot()
    target = np.array([0.0, 0.0, 0.95])
    for a in ex.move(target, speed=0.5, tol=0.005, budget=50, integral=integral):
        ex.scene.apply(a)
    err = float(np.linalg.norm(ex.scene.hand() - target))
    assert (err < 0.005) == (integral and not touching)


def test_after_a_drawer_the_hand_leans_back_where_its_upright_wrist_would_stand_on_a_wall():
    base = ((-0.66, 0.0, 0.5), (0.01, 0.01, 0.01))  # the arm's base: the wrist faces away
    grasp = np.array([0.0, 0.0, 0.93])
    # an open drawer's side wall 4 cm ahead of the grasp (away from the base), its top at
    # 1.12 m: where link 6 (14-29 cm over the grip site, 5.5 cm ahead of it) would rest
    wall = ((0.04, 0.0, 1.09), (0.003, 0.1, 0.03))
    lean = expert({"robot0_base": base, "wall": wall}, after_fixture=True)._lean(grasp, "bowl")
    # fingertips forward along the base-to-grasp line, by 25 degrees; the closing axis (y)
    # kept
    assert lean @ np.array([0.0, 0.0, -1.0]) == pytest.approx(
        [np.sin(np.radians(25)), 0.0, -np.cos(np.radians(25))])
    assert lean @ np.array([0.0, 1.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0])
    # the wall 10 cm ahead, or before any drawer skill: upright
    far = ((0.1, 0.0, 1.09), (0.003, 0.1, 0.03))
    assert expert({"robot0_base": base, "wall": far}, after_fixture=True)._lean(
        grasp, "bowl") is None
    assert expert({"robot0_base": base, "wall": wall})._lean(grasp, "bowl") is None


def test_the_level_hand_goes_high_first_where_its_body_would_sweep_what_stands_in_front():
    # the hand 15 cm over the bowl's top and 30 cm back, going to 8 cm in front of a handle at
    # 1.015 m: its body reaches 10 cm under the grip site, to 0.915 m, under the bowl's top
    # (0.95 m) on the straight way
    hand, far = np.array([-0.3, 0.0, 1.17]), np.array([0.2, 0.0, 1.015])
    cabinet = ((0.27, 0.0, 1.0), (0.05, 0.2, 0.1))  # the handle's own, 2 cm on: left out
    ex = expert({"cabinet": cabinet})
    assert ex._level_way_blocked("cabinet", hand, far)  # the bowl, on the way
    # the way 20 cm beside the bowl, or a handle high enough for the body to pass over it
    assert not ex._level_way_blocked("cabinet", hand + [0, 0.2, 0], far + [0, 0.2, 0])
    assert not ex._level_way_blocked("cabinet", hand, far + [0, 0, 0.07])


def test_the_hand_touches_only_what_its_geoms_are_in_contact_with():
    # a free finger pad (a body named as robosuite names the gripper's) pressed into the bowl's
    # top, then 5 cm over it
    for z, touching in ((0.95, True), (1.0, False)):
        m = mujoco.MjModel.from_xml_string(
            f'<mujoco><worldbody>{BOWL}<body name="gripper0_pad" pos="0 0 {z}"><freejoint/>'
            '<geom type="box" size="0.01 0.01 0.01"/></body></worldbody></mujoco>')
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        raw = SimpleNamespace(objects_dict={}, fixtures_dict={}, robots=[None])
        assert Scene(SimpleNamespace(model=m, data=d, raw=raw)).hand_touches() == touching


def test_a_drawer_handle_too_low_for_the_level_hand_is_worked_with_pitched_fingers():
    # a cabinet standing on the table at 0.90 m (libero-goal's): its bottom drawer's bar at
    # 0.946 m, where the level hand's body (10 cm under the grip site) would go 5 cm into the
    # table; the middle drawer's at 0.996 m, where it clears the table by 4 mm
    cabinet = ((0.0, -0.26, 1.05), (0.11, 0.09, 0.15))
    ex = expert({"cabinet": cabinet})
    assert ex._too_low(np.array([0.03, -0.15, 0.946]), "cabinet")
    assert not ex._too_low(np.array([0.03, -0.15, 0.996]), "cabinet")
    # pitched: fingers 55 degrees from straight down towards the cabinet (the drawer comes out
    # along +y), closing along the bar (x)
    ex.pointing_down, ex.closing0, ex.yaw = np.diag([1.0, -1.0, -1.0]), np.array([0.0, 1.0]), 0.0
    fingers = ex._pitched(np.array([0.0, 1.0]))
    pitch = np.radians(55.0)
    assert fingers == pytest.approx([0.0, -np.sin(pitch), -np.cos(pitch)])
    closing = _rz(ex.yaw)[:2, :2] @ ex.closing0
    assert abs(closing[0]) == pytest.approx(1.0)
