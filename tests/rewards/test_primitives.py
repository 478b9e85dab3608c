import math

import pytest
import torch

from vls.rewards import primitives as P


def line(a, b, n=9):
    """[1, n, 3] straight path from a to b."""
    w = torch.linspace(0, 1, n)[:, None]
    return ((1 - w) * torch.tensor(a) + w * torch.tensor(b))[None]


def test_distances_golden():
    path = line([0.0, 0.0, 0.0], [0.1, 0.0, 0.0])
    p = torch.tensor([0.05, 0.03, 0.0])
    assert P.dist_end(path, p).item() == pytest.approx((0.05**2 + 0.03**2) ** 0.5)
    assert P.dist_min(path, p, temperature=1e-4).item() == pytest.approx(0.03, abs=1e-3)
    assert P.dist_min(path, p).item() >= 0.03 - 1e-6  # a soft min never under-estimates
    assert P.dist_mean(line([0, 0, 0], [0, 0, 0]), torch.tensor([0.0, 0.0, 0.1])).item() == (
        pytest.approx(0.1))


def test_reach_touch_hold():
    p = torch.tensor([0.1, 0.0, 0.0])
    to_p, away = line([0, 0, 0], [0.1, 0, 0]), line([0, 0, 0], [-0.1, 0, 0])
    assert P.reach(to_p, p).item() == pytest.approx(1.0)
    assert P.reach(away, p).item() == pytest.approx(torch.exp(torch.tensor(-0.2 / 0.05)).item())
    through = line([0.1, 0, 0], [0.1, 0.2, 0])
    assert P.touch(through, p).item() > 0.9 and P.reach(through, p).item() < 0.1
    assert P.reach_then_hold(line([0.1, 0, 0], [0.1, 0, 0]), p).item() == pytest.approx(1.0)
    assert P.reach_then_hold(to_p, p).item() < P.reach(to_p, p).item()


def test_constraints():
    high, low = line([0, 0, 0.2], [0.1, 0, 0.2]), line([0, 0, 0.2], [0.1, 0, -0.05])
    assert P.above_plane(high, 0.0).item() > 0.99 and P.above_plane(low, 0.0).item() < 0.01
    # golden: 8 points all 3 mm over the plane score sigmoid(0.3), whatever their number (a
    # soft minimum put them margin * ln 8 = 2.1 cm lower: 0.14)
    level = line([0, 0, 0.003], [0.1, 0, 0.003], n=8)
    sig = torch.sigmoid(torch.tensor([0.3, -1.0]))
    assert P.above_plane(level, 0.0).item() == pytest.approx(sig[0].item())
    dip = level.clone()
    dip[0, 3, 2] = -0.01  # one point 1 cm under it decides
    assert P.above_plane(dip, 0.0).item() == pytest.approx(sig[1].item())
    lo, hi = torch.tensor([-0.1, -0.1, 0.0]), torch.tensor([0.2, 0.1, 0.3])
    assert P.inside_box(high, lo, hi).item() > 0.99
    assert P.inside_box(line([0, 0, 0.2], [0.5, 0, 0.2]), lo, hi).item() < 0.01
    obstacle = torch.tensor([0.05, 0.0, 0.2])
    assert P.away_from(high, obstacle).item() < 0.01
    assert P.away_from(line([0, 0.2, 0.2], [0.1, 0.2, 0.2]), obstacle).item() > 0.99


def test_directions_and_approach():
    up = torch.tensor([0.0, 0.0, 1.0])
    lift = line([0, 0, 0.02], [0, 0, 0.12])
    assert P.move_along(lift, up, 0.10).item() == pytest.approx(1.0)
    assert P.move_along(lift, -up, 0.10).item() < 0.01
    cube = torch.tensor([0.0, 0.0, 0.02])
    from_above = line([0.0, 0.0, 0.15], [0.0, 0.0, 0.02])
    from_side = line([0.15, 0.0, 0.02], [0.0, 0.0, 0.02])
    assert P.approach_from_above(from_above, cube).item() > P.approach_from_above(
        from_side, cube).item()


def test_a_wide_object_is_entered_over_its_wall_not_through_it():
    """The LIBERO dev trace (seed 1022): paths into the side of a bowl ended on its rim on
    paper, so the grasp stage scored 0.8 while the hand pushed on the wall 8.5 cm out. With a
    radius, points outside it must keep `height` above the centre."""
    bowl = torch.tensor([0.0, 0.0, 0.03])
    kw = dict(height=0.05, scale=0.02, radius=0.06, inner=0.036)
    rim = [0.045, 0.0, 0.03]  # the end: on the rim, at the centre's height
    through = line([0.15, 0.0, 0.03], rim)  # level, into the wall
    over = torch.cat([line([0.15, 0.0, 0.10], [0.05, 0.0, 0.09], n=9),
                      line([0.045, 0.0, 0.08], rim, n=8)], dim=1)  # over the wall, then down
    r_over, r_through = (P.approach_from_above(x, bowl, **kw).item() for x in (over, through))
    assert r_over > 0.7 and r_through < 0.25 and r_over > 4 * r_through
    # a small object (no radius) keeps the old rule: not below its height before the end
    cube = torch.tensor([0.0, 0.0, 0.02])
    level = line([0.05, 0.0, 0.02], [0.0, 0.0, 0.02])
    assert P.approach_from_above(level, cube, height=0.05, scale=0.02).item() > 0.3


def test_a_tall_object_is_come_to_over_its_top_not_into_its_side():
    """LIBERO's orange juice carton (object dev seed 1020) was pushed over by a hand that came
    at it below its top from 5-8 cm aside. With `clear`, points more than `lane` out must keep
    `clear` over the grasp point; the end and the path over the top score as before."""
    grasp = torch.tensor([0.0, 0.0, 0.10])  # 2.5 cm under the top of a 14 cm carton
    kw = dict(height=0.05, scale=0.02)
    side = line([0.12, 0.0, 0.13], [0.0, 0.0, 0.10])  # from 12 cm out, under the top + 2 cm
    over = torch.cat([line([0.12, 0.0, 0.16], [0.01, 0.0, 0.16], n=9),
                      line([0.0, 0.0, 0.15], [0.0, 0.0, 0.10], n=8)], dim=1)
    r = {name: P.approach_from_above(x, grasp, **kw, clear=0.045).item()
         for name, x in (("side", side), ("over", over))}
    assert r["over"] > 0.6 and r["over"] > 3 * r["side"]
    # without `clear` the side path is not told apart (the old rule: not below the point)
    assert P.approach_from_above(side, grasp, **kw).item() > 0.6
    assert P.approach_from_above(over, grasp, **kw, clear=0.045).item() == pytest.approx(
        P.approach_from_above(over, grasp, **kw).item(), rel=0.02)
    low = side.clone().requires_grad_(True)
    P.approach_from_above(low, grasp, **kw, clear=0.045).sum().backward()
    assert low.grad[0, 1:-1, 2].max() > 0  # ascent lifts the lowest point beside it


def test_a_chunk_too_short_to_reach_the_rim_is_asked_to_stay_over_it():
    """A chunk that ends outside the rim is pulled to `height` over the centre, not down to it
    (the LIBERO dev trace, seed 1022: pulled down from 24 cm out, the hand came in low and
    pushed on the bowl's side for the rest of the episode)."""
    bowl = torch.tensor([0.0, 0.0, 0.03])
    kw = dict(height=0.05, scale=0.02, radius=0.06, inner=0.036)
    start = [0.30, 0.0, 0.15]
    high = line(start, [0.20, 0.0, 0.08])  # 20 cm out, 5 cm over the centre
    low = line(start, [0.20, 0.0, 0.03]).requires_grad_(True)  # 20 cm out, at its height
    assert P.approach_from_above(high, bowl, **kw).item() > P.approach_from_above(
        low, bowl, **kw).item()
    P.approach_from_above(low, bowl, **kw).sum().backward()
    assert low.grad[0, -1, 2] > 0  # ascent lifts the end


def test_gripper_smoothness_and_combinators():
    closed, opened = torch.tensor([[-1.0, 1.0]]), torch.tensor([[1.0, -1.0]])
    assert P.gripper_closed_at_end(closed).item() > 0.99 > P.gripper_closed_at_end(opened).item()
    assert P.gripper_open_at_end(opened).item() > 0.99
    held, half = torch.ones(1, 4), torch.tensor([[1.0, 1.0, -1.0, -1.0]])
    assert P.gripper_held_closed(held).item() > 0.99
    assert P.gripper_held_closed(half).item() == pytest.approx(0.5, abs=0.01)


def test_gripper_closes_at_wants_open_fingers_until_the_object():
    cube = torch.tensor([0.0, 0.0, 0.02])
    descend = line([0.0, 0.0, 0.14], [0.0, 0.0, 0.0], n=8)  # 7 actions from 12 cm .. 0 cm away
    open_then_close = torch.tensor([[-1.0] * 6 + [1.0]])  # closes at 0 cm
    r = lambda grip: P.gripper_closes_at(descend, grip, cube).item()  # noqa: E731
    assert r(open_then_close) > 0.93  # (2 cm away, open, is half-way into the margin)
    assert r(torch.ones(1, 7)) < 0.2  # closed on the way down: on top of the cube
    assert 0.75 < r(-torch.ones(1, 7)) < 0.85  # never closes: the last steps are wrong
    away = line([0.3, 0.0, 0.14], [0.3, 0.0, 0.02], n=8)
    assert P.gripper_closes_at(away, -torch.ones(1, 7), cube).item() > 0.99


def test_gripper_shuts_there_asks_every_action_at_the_rim_to_close():
    bowl = torch.tensor([0.0, 0.0, 0.0])
    to_rim = line([0.0, 0.15, 0.10], [0.0, 0.045, 0.0], n=9)  # 8 actions, ending at its rim
    shut = torch.tensor([[-1.0] * 6 + [1.0] * 2])  # the last two start at the rim: shut there
    r = lambda path, grip: P.gripper_shuts_there(path, grip, bowl, radius=0.06).item()  # noqa
    assert r(to_rim, shut) > 0.98
    assert r(to_rim, -torch.ones(1, 8)) < 0.8  # its one action at the rim left open
    elsewhere = line([0.0, 0.3, 0.10], [0.0, 0.2, 0.0], n=9)
    assert r(elsewhere, -torch.ones(1, 8)) > 0.99  # not there: not judged
    above = line([0.0, 0.045, 0.10], [0.0, 0.045, 0.05], n=9)  # over the rim, 5 cm up
    assert r(above, -torch.ones(1, 8)) > 0.99  # too high to close: not judged
    # already at the rim: the chunk's first actions (the ones executed) are asked to close,
    # not only its last ones, which the next chunk would replace
    hold = line([0.0, 0.045, 0.0], [0.0, 0.046, 0.0], n=9)
    assert r(hold, -torch.ones(1, 8)) == pytest.approx(0.5, abs=0.01)  # open all along: halved
    grip = (-torch.ones(1, 8)).requires_grad_(True)
    P.gripper_shuts_there(hold, grip, bowl).sum().backward()
    assert (grip.grad[0] > 0).all()
    grip = (-torch.ones(1, 8)).requires_grad_(True)
    P.gripper_shuts_there(to_rim, grip, bowl).sum().backward()
    assert (grip.grad[0, -1] > 0) and (grip.grad[0, :4].abs() < 1e-6).all()  # only at the rim


def test_a_close_begun_at_the_object_is_kept_as_the_path_drifts_off_it():
    # the hand is at a flat box for two actions, then its path drifts 3 cm off along x (the
    # pudding trace, LIBERO object dev seed 1020); what it shut on would move with it
    box = torch.tensor([0.0, 0.0, 0.0])
    drift = torch.cat([line([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], n=3),
                       line([0.005, 0.0, 0.0], [0.03, 0.0, 0.0], n=6)], dim=1)  # 8 actions
    held = torch.ones(1, 8)
    reopened = torch.tensor([[1.0, 1.0] + [-1.0] * 6])  # shut at the box, open as it drifts
    near = {"radius": 0.02, "height": 0.009}
    stay = lambda g: P.gripper_open_until_near(drift, g, box, **near).item()  # noqa: E731
    shut = lambda g: P.gripper_shuts_there(drift, g, box, **near).item()  # noqa: E731
    assert stay(held) > 0.8  # closing after the hand was there: free (0.47 judged per action)
    per_action = P.gripper_open_until_near(drift, held, box, keep=False, **near).item()
    assert per_action < 0.75  # keep=False (a rim's loose ball): judged where it stands
    assert shut(held) > 0.99 and shut(reopened) < 0.75  # the re-opening is judged
    assert shut(held) - shut(reopened) > 0.25
    grip = reopened.clone().requires_grad_(True)
    (P.gripper_open_until_near(drift, grip, box, **near)
     * P.gripper_shuts_there(drift, grip, box, **near)).sum().backward()
    assert (grip.grad[0, 2:] > 0).all()  # every later action is pushed to stay shut
    # a path that never reaches the box is judged as before: open all along
    off = line([0.0, 0.10, 0.10], [0.0, 0.05, 0.05], n=9)
    assert P.gripper_open_until_near(off, held, box, **near).item() < 0.01
    # the hand right at the box is at least as much "there" as 1 cm off it (a sigmoid of the
    # distance at inner = 0 once halved it at the centre)
    at = lambda x: P.gripper_open_until_near(line([x, 0.0, 0.0], [x, 0.0, 0.0], n=2),  # noqa
                                             torch.ones(1, 1), box, **near).item()
    assert at(0.0) >= at(0.01) > 0.7


def test_every_primitive_is_batched_bounded_and_differentiable():
    torch.manual_seed(0)
    path = (0.1 * torch.randn(5, 9, 3)).requires_grad_(True)
    grip = torch.randn(5, 8)
    p, q = torch.tensor([0.05, 0.0, 0.0]), torch.tensor([0.2, 0.1, 0.3])
    rewards = [P.reach(path, p), P.touch(path, p), P.reach_then_hold(path, p),
               P.above_plane(path, -0.1), P.approach_from_above(path, p), P.over(path, p),
               P.inside_box(path, -q, q), P.sweep_about(path, p, 0.03, 1.0),
               P.away_from(path, p), P.move_along(path, q, 0.05), P.smoothness(path),
               P.soft_and(P.reach(path, p), P.touch(path, q)), P.soft_or(P.reach(path, q)),
               P.closeness(P.dist_mean(path, p)), P.squash(P.dist_min(path, q))]
    for r in rewards:
        assert r.shape == (5,) and ((r >= 0) & (r <= 1)).all()
        (g,) = torch.autograd.grad(r.sum(), path)
        assert torch.isfinite(g).all() and (g != 0).any()
    (g,) = torch.autograd.grad(P.gripper_closes_at(path, grip, p).sum(), path)
    assert torch.isfinite(g).all()
    for r in (P.gripper_closed_at_end(grip), P.gripper_open_at_end(grip),
              P.gripper_held_closed(grip), P.gripper_closes_at(path, grip, p),
              P.gripper_shuts_there(path, grip, p), P.gripper_opens_there(path, grip, p),
              P.gripper_closed_until_near(path, grip, p)):
        assert r.shape == (5,) and ((r >= 0) & (r <= 1)).all()


def test_a_wide_objects_grasp_is_on_its_rim_not_its_middle():
    bowl = torch.tensor([0.0, 0.0, 0.0])
    to_middle = line([0.0, 0.0, 0.10], [0.0, 0.0, 0.0], n=9)
    to_rim = line([0.0, 0.045, 0.10], [0.0, 0.045, 0.0], n=9)
    ring = {"radius": 0.06, "inner": 0.036}
    reward = lambda path, **k: P.approach_from_above(path, bowl, scale=0.02, **k).item()  # noqa
    assert reward(to_middle, radius=0.06) == pytest.approx(reward(to_rim, radius=0.06), abs=0.02)
    assert reward(to_rim, **ring) > 0.9 and reward(to_middle, **ring) < 0.6 * reward(to_rim, **ring)
    shut = lambda path: P.gripper_shuts_there(path, -torch.ones(1, 8), bowl, **ring).item()  # noqa
    assert shut(to_rim) < 0.8  # open at the rim: judged
    assert shut(to_middle) > 0.99  # in the middle: not where a close holds anything


def test_over_is_anywhere_above_the_target_within_its_radius():
    plate = torch.tensor([0.0, 0.0, 0.0])
    r = lambda end: P.over(line([0.3, 0.0, 0.2], end, n=9), plate, radius=0.045,  # noqa
                           height=0.05).item()
    for end in ([0.0, 0.0, 0.07], [0.03, -0.02, 0.06], [0.0, 0.0, 0.25]):  # carried high or low
        assert r(end) > 0.99
    assert r([0.0, 0.0, 0.02]) == pytest.approx(math.exp(-1.0), abs=0.01)  # 3 cm too low
    assert r([0.075, 0.0, 0.10]) == pytest.approx(math.exp(-1.0), abs=0.01)  # 3 cm outside
    # a reach for the one point 10 cm over it scored the carry of the LIBERO trace (hand 7.3 cm
    # up, 5 cm aside) at 0.31; `over` with a plate's radius counts it as over
    held = [-0.035, 0.037, 0.073]
    assert P.reach(line([0.3, 0.0, 0.2], held, n=9), torch.tensor([0.0, 0.0, 0.10])).item() < 0.35
    assert P.over(line([0.3, 0.0, 0.2], held, n=9), plate, radius=0.06).item() > 0.99
    path = line([0.3, 0.0, 0.2], [0.1, 0.0, 0.02], n=9).requires_grad_(True)
    P.over(path, plate).sum().backward()
    assert path.grad[0, -1, 0] < 0 and path.grad[0, -1, 2] > 0  # ascent: towards it and up
    # with a ceiling, 3 cm above it costs what 3 cm below the floor does, and ascent is down
    capped = lambda end: P.over(line([0.3, 0.0, 0.2], end, n=9), plate, radius=0.045,  # noqa
                                height=0.05, ceiling=0.20).item()
    assert capped([0.0, 0.0, 0.15]) > 0.99
    assert capped([0.0, 0.0, 0.23]) == pytest.approx(math.exp(-1.0), abs=0.01)
    high = line([0.3, 0.0, 0.2], [0.0, 0.0, 0.29], n=9).requires_grad_(True)
    P.over(high, plate, ceiling=0.20).sum().backward()
    assert high.grad[0, -1, 2] < 0


def test_gripper_opens_there_asks_the_actions_over_the_target_to_open():
    spot = torch.tensor([0.0, 0.0, 0.04])  # where a carried object is let go
    down = line([0.0, 0.0, 0.15], [0.0, 0.0, 0.04], n=9)  # 8 actions, the last ones there
    r = lambda path, grip: P.gripper_opens_there(path, grip, spot, radius=0.045,  # noqa
                                                 height=0.03).item()
    assert r(down, torch.tensor([[1.0] * 5 + [-1.0] * 3])) > 0.98  # opens once there
    assert r(down, torch.ones(1, 8)) < 0.8  # held shut there: judged
    away = line([0.3, 0.0, 0.15], [0.2, 0.0, 0.04], n=9)
    assert r(away, torch.ones(1, 8)) > 0.99  # not over it: not judged
    grip = torch.ones(1, 8).requires_grad_(True)
    P.gripper_opens_there(down, grip, spot).sum().backward()
    assert grip.grad[0, -1] < 0 and grip.grad[0, 0].abs() < 1e-6  # open there, not before


def test_gripper_closed_until_near_keeps_the_hold_until_the_release_spot():
    spot = torch.tensor([0.0, 0.0, 0.04])
    down = line([0.0, 0.0, 0.20], [0.0, 0.0, 0.04], n=9)  # 2 cm per action
    r = lambda grip: P.gripper_closed_until_near(down, grip, spot, radius=0.04).item()  # noqa
    assert r(torch.tensor([[1.0] * 7 + [-1.0]])) > 0.98  # let go 2 cm from it
    assert r(-torch.ones(1, 8)) < 0.3  # let go 16 cm up: the bowl falls
    grip = (-torch.ones(1, 8)).requires_grad_(True)
    P.gripper_closed_until_near(down, grip, spot, radius=0.04).sum().backward()
    assert grip.grad[0, 0] > 0 and grip.grad[0, -1].abs() < 1e-3  # shut far, free near


def test_rise_to_pulls_up_from_far_below():
    low = line([0.0, 0.0, 0.0], [0.0, 0.0, 0.02], n=9).requires_grad_(True)
    assert P.rise_to(low, 0.05).item() == pytest.approx(math.exp(-1.0), abs=1e-4)  # 3 cm short
    assert P.rise_to(line([0.0, 0.0, 0.0], [0.0, 0.0, 0.2], n=9), 0.05).item() == 1.0
    P.rise_to(low, 0.10).sum().backward()  # 8 cm below: a sigmoid plane would be flat here
    assert low.grad[0, -1, 2] > 1.0 and (low.grad[0, :-1] == 0).all()


def test_a_rim_is_taken_where_the_fingers_close_across_its_wall():
    bowl, y = torch.tensor([0.0, 0.0, 0.0]), torch.tensor([0.0, 1.0])  # fingers close along y
    ring = {"radius": 0.06, "inner": 0.036}
    at_y = line([0.0, 0.045, 0.10], [0.0, -0.045, 0.0], n=9)  # the rim at -y: across the wall
    at_x = line([0.045, 0.0, 0.10], [0.045, 0.0, 0.0], n=9)  # at +x: the fingers along it
    reward = lambda path, **k: P.approach_from_above(path, bowl, scale=0.02, **k).item()  # noqa
    assert reward(at_x, **ring) == pytest.approx(reward(at_y, **ring), abs=0.02)  # no axis
    assert reward(at_y, axis=y, **ring) > 0.9 and reward(at_x, axis=y, **ring) < 0.45
    shut = lambda path, **k: P.gripper_shuts_there(path, -torch.ones(1, 8), bowl, **ring,  # noqa
                                                   **k).item()
    assert shut(at_y, axis=y) < 0.9  # open at a rim spot: judged
    assert shut(at_x, axis=y) > 0.99 and shut(at_x) < 0.8  # beside the axis: not a grasp spot


def test_the_gripper_stays_open_off_the_rim_spots():
    bowl, y = torch.tensor([0.0, 0.0, 0.0]), torch.tensor([0.0, 1.0])
    ring = {"radius": 0.06, "inner": 0.036, "axis": y}
    shut = torch.ones(1, 8)
    beside = line([0.0, 0.075, 0.0], [0.0, 0.07, 0.0], n=9)  # outside its wall, at its height
    at_rim = line([0.0, 0.045, 0.06], [0.0, 0.045, 0.0], n=9)
    r = lambda path, g: P.gripper_open_elsewhere(path, g, bowl, **ring).item()  # noqa
    assert r(beside, shut) < 0.1 and r(beside, -shut) > 0.99  # shut against the wall: no
    assert r(at_rim, torch.tensor([[-1.0] * 6 + [1.0] * 2])) > 0.9  # shut at the rim: free
    # open_until_near's 8 cm ball let the fingers shut 7 cm out (LIBERO dev seed 1020)
    assert P.gripper_open_until_near(beside, shut, bowl, radius=0.08).item() > 0.5


def arc(p, radius, a0, a1, n=9, z=0.0):
    """[1, n, 3] path along the circle of `radius` round p's vertical axis, angles a0 -> a1."""
    a = torch.linspace(a0, a1, n)
    return torch.stack([p[0] + radius * torch.cos(a), p[1] + radius * torch.sin(a),
                        torch.full_like(a, float(p[2]) + z)], dim=-1)[None]


def smooth(s):
    """sweep_about's smooth clamp of the swept share to [0, 1]."""
    return (math.log1p(math.exp(10 * s)) - math.log1p(math.exp(10 * (s - 1)))) / 10


def test_sweep_about_pays_for_the_turn_in_its_direction_on_its_circle():
    p = torch.tensor([0.1, -0.2, 0.9])
    # a counterclockwise quarter turn on the circle: the whole angle, golden numbers
    ccw = P.sweep_about(arc(p, 0.03, 0.0, math.pi / 2), p, 0.03, math.pi / 2)
    assert ccw.item() == pytest.approx(0.25 + 0.75 * smooth(1.0), abs=1e-4)
    half = P.sweep_about(arc(p, 0.03, 0.0, math.pi / 4), p, 0.03, math.pi / 2)
    assert half.item() == pytest.approx(0.25 + 0.75 * smooth(0.5), abs=1e-4)
    # the same turn clockwise is asked for by a negative angle, and the wrong way earns the floor
    assert P.sweep_about(arc(p, 0.03, 0.0, -math.pi / 2), p, 0.03, -math.pi / 2).item() \
        == pytest.approx(ccw.item(), abs=1e-6)
    back = P.sweep_about(arc(p, 0.03, 0.0, -math.pi / 2), p, 0.03, math.pi / 2)
    assert back.item() == pytest.approx(0.25 + 0.75 * smooth(-1.0), abs=1e-4) and back < 0.26
    # across the angle's wrap (pi -> -pi) the turn is counted, not the jump
    across = P.sweep_about(arc(p, 0.03, 3 * math.pi / 4, 5 * math.pi / 4), p, 0.03, math.pi / 2)
    assert across.item() == pytest.approx(ccw.item(), abs=1e-5)
    # off the circle (2 cm out, or 2 cm high) the score falls by exp(-0.02 / scale)
    wide = P.sweep_about(arc(p, 0.05, 0.0, math.pi / 2), p, 0.03, math.pi / 2)
    high = P.sweep_about(arc(p, 0.03, 0.0, math.pi / 2, z=0.02), p, 0.03, math.pi / 2)
    for r in (wide, high):
        assert r.item() == pytest.approx(ccw.item() * math.exp(-1.0), rel=1e-4)
    # a hand at rest on the circle is pulled round it, counterclockwise
    still = arc(p, 0.03, 0.0, 0.0).requires_grad_(True)
    jitter = 1e-4 * torch.randn(1, 9, 3, generator=torch.Generator().manual_seed(0))
    (g,) = torch.autograd.grad(P.sweep_about(still + jitter, p, 0.03, 1.0).sum(), still)
    assert g[0, -1, 1] > 0 and torch.isfinite(g).all()  # the end, at angle 0, is pushed to +y
    with pytest.raises(ValueError, match="non-zero angle"):
        P.sweep_about(still, p, 0.03, 0.0)


def test_approach_along_takes_a_handle_from_its_front():
    """A handle under a ledge is reached along its drawer's outward direction: straight in
    from the front scores 1, down from above (through the ledge) and in from behind the handle
    score less; with direction up it agrees with approach_from_above for a narrow object."""
    handle = torch.tensor([0.0, 0.0, 1.0])
    out = torch.tensor([1.0, 0.0, 0.0])
    front = line([0.15, 0.0, 1.0], [0.0, 0.0, 1.0])
    above = line([0.0, 0.0, 1.15], [0.0, 0.0, 1.0])
    behind = line([-0.15, 0.0, 1.0], [0.0, 0.0, 1.0])
    r_front, r_above, r_behind = (P.approach_along(x, handle, out, scale=0.02).item()
                                  for x in (front, above, behind))
    assert r_front > 0.95
    assert r_front > r_above + 0.2 and r_front > r_behind + 0.2
    up = torch.tensor([0.0, 0.0, 1.0])
    for x in (front, above):
        assert P.approach_along(x, handle, up, scale=0.02).item() == pytest.approx(
            P.approach_from_above(x, handle, scale=0.02).item(), rel=0.35)
    x = front.clone().requires_grad_(True)
    P.approach_along(x, handle, out).sum().backward()
    assert torch.isfinite(x.grad).all()
