"""Differentiable reward primitives over an end-effector path and keypoints.

Shapes and units (see `vls.rewards.decoding`):
  path     `[B, P, 3]` metres, P = T + 1 points, path[:, 0] the current position
  grip     `[B, T]` gripper command (+1 closed, -1 open, Meta-World)
  p, lo..  `[3]` metres (a keypoint `kp[i]`, or a point made from keypoints)
  scale    metres: the distance at which a closeness falls to 1/e
Every primitive returns `[B]` in [0, 1], 1 = satisfied, and is smooth enough to guide with.
"""

from __future__ import annotations

import torch
from torch import Tensor

# -- distances, metres, [B] -------------------------------------------------------------------


def dist_end(path: Tensor, p: Tensor) -> Tensor:
    """Distance of the path's end point to p."""
    return torch.linalg.vector_norm(path[:, -1] - p, dim=-1)


def dist_min(path: Tensor, p: Tensor, temperature: float = 0.01) -> Tensor:
    """Soft minimum over the path of the distance to p: the softmax(-d / temperature)-weighted
    mean distance (temperature in metres), between the true minimum and the mean."""
    d = torch.linalg.vector_norm(path - p, dim=-1)  # [B, P]
    return (torch.softmax(-d / temperature, dim=1) * d).sum(dim=1)


def dist_mean(path: Tensor, p: Tensor) -> Tensor:
    """Mean over the path's points of the distance to p."""
    return torch.linalg.vector_norm(path - p, dim=-1).mean(dim=1)


# -- [0, 1] rewards ----------------------------------------------------------------------------


def closeness(d: Tensor, scale: float = 0.05) -> Tensor:
    """exp(-d / scale): 1 at d = 0, 1/e at d = scale."""
    return torch.exp(-d / scale)


def squash(cost: Tensor, scale: float = 1.0) -> Tensor:
    """Map a raw cost >= 0 (or a negative reward -cost) into (0, 1]: exp(-|cost| / scale)."""
    return torch.exp(-cost.abs() / scale)


def reach(path: Tensor, p: Tensor, scale: float = 0.05) -> Tensor:
    """The path ends at p."""
    return closeness(dist_end(path, p), scale)


def touch(path: Tensor, p: Tensor, scale: float = 0.03) -> Tensor:
    """The path passes through p at some point."""
    return closeness(dist_min(path, p), scale).clamp(0.0, 1.0)


def reach_then_hold(path: Tensor, p: Tensor, start: float = 0.5, scale: float = 0.05) -> Tensor:
    """The path is at p over its last (1 - start) fraction: mean closeness of those points."""
    k = min(int(start * path.shape[1]), path.shape[1] - 1)
    return closeness(torch.linalg.vector_norm(path[:, k:] - p, dim=-1), scale).mean(dim=1)


def above_plane(path: Tensor, z: float | Tensor, margin: float = 0.01) -> Tensor:
    """Every point stays above height z: sigmoid((lowest point - z) / margin), margin metres of
    softness. The lowest point itself (its gradient reaches that point only): the soft minimum
    `-margin * logsumexp(-z / margin)` used before sits margin * ln(T) below equal heights, so
    8 points held 3 mm over z scored 0.14 rather than 0.57, and a bowl carried 5 cm over the
    plate kept its carry stage below threshold for 13 chunks (LIBERO dev seed 1020)."""
    low = path[..., 2].amin(dim=1)
    return torch.sigmoid((low - z) / margin)


RIM_TOL = 0.015  # m: how far off the closing axis's line a hand at a rim counts as there


def _ring(flat: Tensor, inner: float, radius: float) -> Tensor:
    """How far a horizontal distance `flat` lies outside the ring inner <= flat <= radius."""
    return torch.relu(flat - radius) + torch.relu(inner - flat)


def _rim_miss(off: Tensor, inner: float, radius: float, axis: Tensor | None) -> Tensor:
    """How far (metres) horizontal offsets `off [..., 2]` from a wide object's centre lie from
    its rim: outside the ring inner..radius, and with an `axis`, also off the axis's line
    (fingers closing along the wall, not across it, hold nothing)."""
    if axis is None:
        return _ring(torch.linalg.vector_norm(off, dim=-1), inner, radius)
    along, across = _on_axis(off, axis)
    return torch.sqrt(_ring(along, inner, radius) ** 2 + across ** 2 + 1e-12)


def _on_axis(off: Tensor, axis: Tensor) -> tuple[Tensor, Tensor]:
    """|component| of horizontal offsets `off [..., 2]` along the (horizontal) axis, and their
    distance from its line, metres."""
    a = axis[:2] / torch.linalg.vector_norm(axis[:2]).clamp_min(1e-9)
    return (off * a).sum(dim=-1).abs(), (off[..., 0] * a[1] - off[..., 1] * a[0]).abs()


def approach_from_above(path: Tensor, p: Tensor, height: float = 0.05,
                        scale: float = 0.05, radius: float = 0.0, inner: float = 0.0,
                        axis: Tensor | None = None, clear: float = 0.0,
                        lane: float = 0.02) -> Tensor:
    """End at p, arriving from above: the path's last half keeps within the cylinder over p
    and does not dip below p's height before the end. `radius` (metres): anywhere within that
    horizontal distance of p counts as p (a wide object, a bowl, is taken by its rim, wherever
    the policy's own grasp puts the hand); 0 = p itself. `inner` (metres, < radius): the end
    must also be at least that far out (a rim, not the middle, where the fingers hold nothing);
    with a radius, the path crosses the rim from above: outside it the hand keeps `height` over
    p, so it does not push into the object's side wall. `axis` (a horizontal direction, the
    fingers' closing axis): the rim is taken only where the fingers close across its wall, on
    the two sides of p along the axis (`_rim_miss`); None: anywhere round it. `clear` (metres,
    a narrow object whose top stands over p: a tall one, taken near its top): every point
    before the end that lies farther than `lane` horizontally from p keeps `clear` over p, so
    the hand comes down over the object, not into its side."""
    k = path.shape[1] // 2
    tail = path[:, k:]
    lateral = torch.relu(torch.linalg.vector_norm(tail[..., :2] - p[:2], dim=-1) - radius
                         ).mean(dim=1)
    if radius > 0:
        off = path[:, -1] - p
        flat = _rim_miss(off[:, :2], inner, radius, axis)
        # an end still outside the rim is asked for `height` over p, not p's height: a chunk
        # too short to reach the rim was pulled down to it from afar, and beside the policy's
        # own descent the hand came in at the bowl's height 24 cm out and pushed on its side
        # for 25 chunks (LIBERO dev seed 1022)
        out = torch.sigmoid((torch.linalg.vector_norm(off[:, :2], dim=-1) - radius) / 0.0025)
        dz = off[:, 2] - height * out
        end = closeness(torch.sqrt(flat ** 2 + dz ** 2 + 1e-12), scale)
    else:
        end = reach(path, p, scale)
    over = above_plane(tail[:, :-1], float(p[2]) - 0.01, margin=0.01) if tail.shape[1] > 1 \
        else torch.ones_like(end)
    if radius > 0 and path.shape[1] > 2:
        # a wide object is entered over its wall: every point before the end that lies
        # outside the radius keeps `height` above p, so the hand descends only within the rim
        # (a path into the side of a bowl reached it on paper and never in fact). Only points
        # just outside it (a band of 6 cm) were tried first: the hand then came in low from
        # 12 cm out and stuck there (LIBERO dev seed 1022), where this rule brought it over
        over = over * _over_outside(path, p, radius, height - 0.01, 0.01)
    elif clear > 0 and path.shape[1] > 2:
        # LIBERO's orange juice carton (14 cm tall, taken 2.5 cm under its top) was pushed over
        # by a hand that came at it 3-5 cm over its centre from 5-8 cm aside, in vls and
        # no-prior alike (object dev seed 1020): beside it the hand keeps over its top
        over = over * _over_outside(path, p, lane, clear - 0.01, 0.005)  # 0.88 at clear
    return soft_and(end, closeness(lateral, scale + height), over)


def _over_outside(path: Tensor, p: Tensor, radius: float, rise: float, margin: float
                  ) -> Tensor:
    """`[B]`: every point of the path but its first and last that lies farther than `radius`
    (metres) from p horizontally is at least `rise` over p (a sigmoid of `margin` metres); the
    worst point decides."""
    mid = path[:, 1:-1]
    near = torch.sigmoid((torch.linalg.vector_norm(mid[..., :2] - p[:2], dim=-1) - radius)
                         / 0.005)
    up = torch.sigmoid((mid[..., 2] - float(p[2]) - rise) / margin)
    return torch.amin(1.0 - near * (1.0 - up), dim=1)


def approach_along(path: Tensor, p: Tensor, direction: Tensor, scale: float = 0.05,
                   lane: float = 0.05) -> Tensor:
    """End at p, arriving along `direction` (a unit vector, pointing from p to where the hand
    comes from: out of a drawer's face, towards its handle's front): the path's last half keeps
    near the ray p + s * direction, s >= 0 (mean distance from it, exp(-d / (scale + lane))),
    and does not pass p's side beyond it by more than a centimetre. `approach_from_above` for a
    narrow object is this with direction up; a handle under a ledge is taken from its front."""
    u = direction / torch.linalg.vector_norm(direction).clamp_min(1e-9)
    tail = path[:, path.shape[1] // 2:] - p  # [B, T', 3] offsets from p
    s = (tail * u).sum(dim=-1)  # along the ray, metres
    perp = torch.linalg.vector_norm(tail - torch.relu(s)[..., None] * u, dim=-1).mean(dim=1)
    ahead = torch.sigmoid((s[:, :-1] + 0.01) / 0.01).amin(dim=1) if tail.shape[1] > 1 \
        else torch.ones_like(perp)
    return soft_and(reach(path, p, scale), closeness(perp, scale + lane), ahead)


def rise_to(path: Tensor, z: float | Tensor, scale: float = 0.03) -> Tensor:
    """The path ends at or above height z: exp(-(z - end height) / scale) below it, 1 above
    (unlike `above_plane`'s sigmoid, it still pulls up from far below)."""
    return closeness(torch.relu(z - path[:, -1, 2]), scale)


def over(path: Tensor, p: Tensor, radius: float = 0.03, height: float = 0.05,
         scale: float = 0.03, ceiling: float | None = None) -> Tensor:
    """End over p: within `radius` metres of it horizontally and at least `height` above it,
    at any height beyond (a carried object held over where it goes, however high the policy
    carries it), or up to `ceiling` metres above it when given. exp(-d / scale), d the end
    point's distance outside that region."""
    off = path[:, -1] - p
    flat = torch.relu(torch.linalg.vector_norm(off[:, :2], dim=-1) - radius)
    level = torch.relu(height - off[:, 2])  # below the floor, or (with a ceiling) above it
    if ceiling is not None:
        level = level + torch.relu(off[:, 2] - ceiling)
    return closeness(torch.sqrt(flat ** 2 + level ** 2 + 1e-12), scale)


def inside_box(path: Tensor, lo: Tensor, hi: Tensor, margin: float = 0.01) -> Tensor:
    """Every point stays inside the axis-aligned box [lo, hi] (soft)."""
    inside = torch.minimum(path - lo, hi - path).amin(dim=-1)  # [B, P] signed depth, metres
    worst = -margin * torch.logsumexp(-inside / margin, dim=1)
    return torch.sigmoid(worst / margin)


def away_from(path: Tensor, p: Tensor, radius: float = 0.05, margin: float = 0.01) -> Tensor:
    """Every point keeps at least `radius` from p (soft; the soft minimum here never
    over-estimates the closest approach)."""
    d = torch.linalg.vector_norm(path - p, dim=-1)
    closest = -margin * torch.logsumexp(-d / margin, dim=1)
    return torch.sigmoid((closest - radius) / margin)


def move_along(path: Tensor, direction: Tensor, distance: float, scale: float = 0.03) -> Tensor:
    """The end point is displaced from the start by `distance` metres along `direction`."""
    u = direction / torch.linalg.vector_norm(direction).clamp_min(1e-9)
    moved = ((path[:, -1] - path[:, 0]) * u).sum(dim=-1)
    return closeness((moved - distance).abs(), scale)


def sweep_about(path: Tensor, p: Tensor, radius: float, angle: float, height: float = 0.0,
                scale: float = 0.02) -> Tensor:
    """Go round p's vertical axis: every point after the first keeps `radius` metres from the
    axis horizontally at p's height + `height`, and the path's angle about the axis advances by
    `angle` radians (> 0: counterclockwise seen from above, < 0: clockwise), as a hand pushing a
    knob's bar round does. exp(-mean distance from that circle / scale), times the share of
    `angle` swept, floored at 0.25 so that the circle still pulls a hand that does not turn
    (a smooth clamp to [0, 1]: a step back costs, a step past `angle` earns nothing)."""
    if angle == 0:
        raise ValueError("sweep_about needs a non-zero angle")
    off = path[..., :2] - p[:2]  # [B, P, 2]
    theta = torch.atan2(off[..., 1], off[..., 0])
    step = theta[:, 1:] - theta[:, :-1]
    step = torch.atan2(torch.sin(step), torch.cos(step))  # wrapped to (-pi, pi]: no jump at pi
    share = step.sum(dim=1) / angle
    beta = 10.0
    share = (torch.nn.functional.softplus(beta * share)
             - torch.nn.functional.softplus(beta * (share - 1.0))) / beta
    ring = torch.linalg.vector_norm(off[:, 1:], dim=-1) - radius
    dz = path[:, 1:, 2] - p[2] - height
    on = closeness(torch.sqrt(ring ** 2 + dz ** 2 + 1e-12).mean(dim=1), scale)
    return on * (0.25 + 0.75 * share)


def gripper_closed_at_end(grip: Tensor, sharpness: float = 5.0) -> Tensor:
    """The last gripper command is 'close' (> 0)."""
    return torch.sigmoid(sharpness * grip[:, -1])


def gripper_open_at_end(grip: Tensor, sharpness: float = 5.0) -> Tensor:
    """The last gripper command is 'open' (< 0)."""
    return torch.sigmoid(-sharpness * grip[:, -1])


def gripper_held_closed(grip: Tensor, sharpness: float = 5.0) -> Tensor:
    """Every gripper command of the chunk is 'close' (the mean of the soft closures): a held
    object stays held while the hand moves."""
    return torch.sigmoid(sharpness * grip).mean(dim=1)


def _far(path: Tensor, p: Tensor, radius: float, margin: float) -> Tensor:
    """`[B, T]` soft indicator that action t starts (at path[:, t]) farther than radius from p."""
    return torch.sigmoid((torch.linalg.vector_norm(path[:, :-1] - p, dim=-1) - radius) / margin)


def gripper_open_until_near(path: Tensor, grip: Tensor, p: Tensor, radius: float = 0.02,
                            sharpness: float = 5.0, margin: float = 0.005,
                            height: float | None = None, keep: bool = True) -> Tensor:
    """The gripper stays open while the hand is farther than `radius` metres from p (with
    `height`: outside the cylinder `radius` round p horizontally and `height` over and under
    it, for a flat object whose top the pads would close over); closing within it is left
    free (fingers closed too early land on top of the object), and with `keep`, so is
    closing at every later action of a path that has been within it (`_since`: what the hand
    shut on moves with it). `keep=False` for a wide object's loose ball (its rim spots are
    `gripper_shuts_there`'s): having passed through it is not having been at a grasp spot, and
    bowls were grasped less often (LIBERO spatial and goal dev seeds 1020-1021: 4 pairs lost,
    1 won). Action t is judged at the position it starts from, path[:, t]."""
    there = (1.0 - _far(path, p, radius, margin)) if height is None \
        else _there(path, p, radius, height, margin, 0.0)
    free = _since(there) if keep else there
    return 1.0 - ((1.0 - free) * torch.sigmoid(sharpness * grip)).mean(dim=1)  # [B]


def _since(there: Tensor) -> Tensor:
    """`[B, T]` soft indicator that the path has been there at action t or before: the most
    `there` so far (a running max, so that many actions each a little there, 12 mm over a flat
    box, do not add up to having been there). A close begun at the object is kept through the
    chunk: judged only where it stood, a path drifting 1-2 cm off a chocolate pudding box as the
    hand closed opened again after 2-4 of its 8 executed steps, chunk after chunk, and never
    shut (LIBERO object, dev seed 1020)."""
    return torch.cummax(there, dim=1).values


def _there(path: Tensor, p: Tensor, radius: float, height: float, margin: float,
           inner: float, axis: Tensor | None = None) -> Tensor:
    """`[B, T]` soft indicator that action t starts (at path[:, t]) within `radius` of p
    horizontally, at least `inner` out (with an `axis`: measured along it, and within RIM_TOL of
    its line: the rim's two sides along the axis), and within `height` of its height."""
    start = path[:, :-1] - p  # [B, T, 3]
    # the height's soft edge is at most half the zone: a 5 mm zone (a flat box's, `height`)
    # with 5 mm edges still counted a hand 12 mm up a fifth there
    level = torch.sigmoid((height - start[..., 2].abs()) / min(margin, height / 2))
    if axis is None:
        flat, across = torch.linalg.vector_norm(start[..., :2], dim=-1), None
    else:
        flat, across = _on_axis(start[..., :2], axis)
    there = torch.sigmoid((radius - flat) / margin) * level
    if inner > 0:  # a sigmoid of the flat distance at inner = 0 halved "there" at p itself
        there = there * torch.sigmoid((flat - inner) / margin)
    return there if across is None else there * torch.sigmoid((RIM_TOL - across) / margin)


def _left(there: Tensor, wrong: Tensor) -> Tensor:
    """1 - half the share of the actions `there` whose gripper is `wrong` (fewer than one
    action there: counted as one; a path never there is not judged)."""
    return 1.0 - 0.5 * (there * wrong).sum(dim=1) / there.sum(dim=1).clamp_min(1.0)


def gripper_shuts_there(path: Tensor, grip: Tensor, p: Tensor, radius: float = 0.06,
                        height: float = 0.02, margin: float = 0.005, inner: float = 0.0,
                        axis: Tensor | None = None, keep: bool = True) -> Tensor:
    """Where the hand is at p, the gripper shuts: every action that starts (at path[:, t])
    within `radius` metres of p horizontally (and at least `inner` out: a rim) and `height` of
    its height, or with `keep` after one that did (`_since`), is asked to close;
    a path that is never there is not judged. In [0.5, 1]: the share of those actions left open
    halves the score at most (an open hand at p grasps nothing; closing on the way is left to
    `gripper_open_until_near`). Judged at every step, not at the chunk's end: only the first
    `n_action_steps` of a chunk run before the next is planned, so a close asked for at the end
    would be put off chunk after chunk. `axis`: the fingers' closing axis, as in
    `approach_from_above` (the rim's two sides along it); `keep=False` with it (a rim, where a
    path may pass one spot on its way to another)."""
    there = _there(path, p, radius, height, margin, inner, axis)
    there = _since(there) if keep else there
    # how open, linear in the command (-1 open .. +1 closed): a sigmoid would be flat at the
    # policy's -1, and its gradient, beside the path's, too small to ever start the close
    return _left(there, ((1.0 - grip) / 2.0).clamp(0.0, 1.0))


def gripper_closed_until_near(path: Tensor, grip: Tensor, p: Tensor, radius: float = 0.04,
                              sharpness: float = 5.0, margin: float = 0.005) -> Tensor:
    """The gripper stays closed while the path is farther than `radius` metres from p: what is
    held is let go only at p (a carry's release spot), not on the way there (the LIBERO trace
    of dev seed 1022: the policy opened 16 cm over the plate, and the bowl fell off it); opening
    within `radius` is left free. The counterpart of `gripper_open_until_near`."""
    far = _far(path, p, radius, margin)
    return 1.0 - (far * torch.sigmoid(-sharpness * grip)).mean(dim=1)  # [B]


def gripper_open_elsewhere(path: Tensor, grip: Tensor, p: Tensor, radius: float = 0.06,
                           inner: float = 0.0, axis: Tensor | None = None,
                           height: float = 0.02, sharpness: float = 5.0, margin: float = 0.005
                           ) -> Tensor:
    """The gripper stays open wherever the hand is not at a grasp spot of p (the spots of
    `gripper_shuts_there`: a wide object's rim, on its two sides along `axis`): fingers shut
    against the outside of a bowl's wall grip it by nothing (LIBERO dev seed 1020, where
    `gripper_open_until_near`'s ball of radius + 2 cm let them shut there)."""
    elsewhere = 1.0 - _there(path, p, radius, height, margin, inner, axis)
    return 1.0 - (elsewhere * torch.sigmoid(sharpness * grip)).mean(dim=1)  # [B]


def gripper_opens_there(path: Tensor, grip: Tensor, p: Tensor, radius: float = 0.05,
                        height: float = 0.03, margin: float = 0.005) -> Tensor:
    """Where the hand is at p, the gripper opens: `gripper_shuts_there` for a release (every
    action starting within `radius` of p horizontally and `height` of its height is asked to
    open, linearly in the command). In [0.5, 1]; a path never there is not judged. A place
    stage puts p where the carried object is let go, over the target."""
    there = _there(path, p, radius, height, margin, 0.0)
    return _left(there, ((1.0 + grip) / 2.0).clamp(0.0, 1.0))


def gripper_closes_at(path: Tensor, grip: Tensor, p: Tensor, radius: float = 0.015,
                      sharpness: float = 5.0, margin: float = 0.005) -> Tensor:
    """A grasp of p: the gripper is open while the hand is farther than `radius` metres from p
    and closed within it (fingers closed too early land on top of the object; open ones at it
    grasp nothing). Action t is judged at the position it starts from, path[:, t]."""
    far = _far(path, p, radius, margin)
    closed = torch.sigmoid(sharpness * grip)  # [B, T]
    return (far * (1.0 - closed) + (1.0 - far) * closed).mean(dim=1)  # [B]


def smoothness(path: Tensor, scale: float = 0.01) -> Tensor:
    """Small accelerations: exp(-RMS of the second difference / scale)."""
    if path.shape[1] < 3:
        return torch.ones(path.shape[0], dtype=path.dtype)
    acc = path[:, 2:] - 2 * path[:, 1:-1] + path[:, :-2]
    return torch.exp(-acc.pow(2).sum(-1).mean(dim=1).sqrt() / scale)


def soft_and(*rewards: Tensor) -> Tensor:
    """All satisfied: the geometric mean (in [0, 1], 1 only when every term is 1)."""
    if not rewards:
        raise ValueError("soft_and needs at least one reward")
    stacked = torch.stack(rewards).clamp_min(1e-12)
    return torch.exp(torch.log(stacked).mean(dim=0))


def soft_or(*rewards: Tensor) -> Tensor:
    """Any satisfied: 1 - prod(1 - r) (in [0, 1])."""
    if not rewards:
        raise ValueError("soft_or needs at least one reward")
    return 1.0 - torch.prod(1.0 - torch.stack(rewards).clamp(0.0, 1.0), dim=0)


PRIMITIVES = {f.__name__: f for f in (
    dist_end, dist_min, dist_mean, closeness, squash, reach, touch, reach_then_hold, above_plane,
    approach_from_above, approach_along, rise_to, over, inside_box, away_from, move_along,
    sweep_about,
    gripper_closed_at_end, gripper_open_at_end, gripper_held_closed, gripper_open_until_near,
    gripper_closes_at, gripper_shuts_there, gripper_opens_there, gripper_open_elsewhere,
    gripper_closed_until_near, smoothness, soft_and, soft_or)}
