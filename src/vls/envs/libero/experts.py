"""Scripted LIBERO experts from privileged simulator state, for collecting demonstrations only.

A plan is read from the task's BDDL goal (`env.goal`), one skill per predicate:
  (on A B) / (in A region)   pick A, carry it over B's body or the region's site (high enough
                             to clear B's holder and whatever stands on the way; off a raised
                             support at its height, then down), lower, release
  (open R)                   grasp the drawer's handle and slide it along its joint
  (turnon S) / (turnoff S)   sweep closed fingers round the stove knob's axis against its bar
  (close R)                  push a drawer in (level hand), or sweep a door shut round its hinge
An (in A R) into a closed drawer opens it first; closing comes after the other predicates.
Skills read object poses and sizes from the simulator (collision geoms' bounding boxes), never
the images. Grasps: objects narrower than the open hand are taken across their narrow side from
above (slid along the long side when the hand's 20 cm wide body would hit a neighbour); wider
ones (bowls, plates) by the rim, one finger inside, on the side with room for the hand at the
grasp and at the place and within the arm's reach. Motion: a proportional
controller on the grip site in world metres (OSC_POSE: a[:3] = 1 -> 5 cm), the hand kept
pointing down at the grasp's yaw (a[3:6] = axis-angle error / 0.5 rad), speed capped near
contact; a grasp's descent adds an integral term once the hand stalls (OSC_POSE's steady error
far out). A skill that runs past its step budget moves on; success is only the env's own check.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from vls.envs.geometry import bounding_box, surface_distance
from vls.envs.libero.scene import Scene

OPEN, CLOSE = -1.0, 1.0
HAND_OPEN_M = 0.075  # the widest object the open Panda hand takes across (it opens 8 cm)
FINGER_DOWN_M = 0.012  # the fingertips reach this far below the grip site
# after a drawer skill, a rim grasp may come down this far (metres) beside its point, across the
# closing direction, and slide in: the open fingers (8 cm) keep a 5 cm rim between them
RIM_SLIDES = (0.0, 0.02, -0.02, 0.04, -0.04)
# the way down to over a grasp goes at the hand's height first where the straight way passes
# within WAY_M (metres) of something whose top stands less than WAY_CLEAR_M under the line's
# end (a swapped orange juice bottle beside the chocolate pudding, knocked into the grasp)
WAY_M, WAY_CLEAR_M = 0.05, 0.03
# after a drawer skill, a grasp whose wrist would stand on something leans the hand back by this
# much (radians) about the horizontal axis across the base-to-grasp line (an open drawer's wall
# beside the bowl, libero-goal's top drawer: 15/20 on seeds 0-19 upright, 20/20 leaning)
LEAN_RAD = np.radians(25.0)
# the level hand's body reaches 10 cm below its grip site (the fingers close vertically): on
# its way to a drawer's handle it goes at its own height first where the straight way passes
# within 5 cm of something whose top stands less than 1 cm under that body (libero-goal's
# middle drawer, seeds 35 and 38: it swept the bowl in front of the cabinet under link 6)
LEVEL_BODY_M = 0.10
# ... so a handle lower than that over what the cabinet stands on (with 2 cm to spare) cannot
# be taken level: libero-goal's bottom drawer (LIBERO-PRO's `task` goal), its bar 3.8 cm over
# the table and the middle drawer's handle 5 cm above it, the pointing-down hand's body resting
# on that. It is dragged open instead: the closed fingers pitched PITCH_RAD towards the
# cabinet, fingertips pressed PRESS_M into the bar's top near its back edge, and the hand
# pulled LEAD_M ahead of itself at full speed, friction taking the drawer along (seeds 10-12:
# open to its stop in 40 steps; a slow pull stuck)
PITCH_RAD, PRESS_M, LEAD_M = np.radians(55.0), 0.03, 0.05
# the fingertips lie this far beyond the grip site along the fingers (the finger collision
# meshes, measured in the site's frame); FINGER_DOWN_M above is the grasps' older, rounder
# figure for the same reach, kept for the grasp heights it sets
TIP_M = 0.009
# `Expert.move(integral=True)`: the error's running sum, this fraction of it a step, capped,
# summed while the hand moves less than STALL_M (metres) a step
KI, I_MAX, STALL_M = 0.1, 0.03, 0.002


def _axis_angle(r: np.ndarray) -> np.ndarray:
    """Rotation matrix [3, 3] -> axis * angle [3] (radians)."""
    c = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(c)
    if angle < 1e-6:
        return np.zeros(3)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    n = np.linalg.norm(v)
    if n < 1e-9:  # angle near pi: the axis from the symmetric part
        _, vecs = np.linalg.eigh((r + r.T) / 2)
        return vecs[:, -1] * angle
    return v / n * angle


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix [3, 3] by `angle` (radians) about the unit `axis` (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class Expert:
    """`.get_action(obs) -> [7]`: runs the plan's skills in order, then holds still."""

    def __init__(self, env: Any, seed: int = 0) -> None:
        self.env, self.scene = env, Scene(env)
        self.pointing_down = self.scene.hand_rot()  # the start orientation
        self.down = self.pointing_down  # the orientation held (yaw aside); drawers: level
        self.closing0 = self.scene.closing_dir()  # the fingers' closing direction at yaw 0
        # set by the drawer skills: an open drawer may overhang the next object, so the next
        # pick also checks room above its grasp and travels high before it descends
        self.after_fixture = False
        self.yaw = 0.0
        self.grip = OPEN
        self.lean: np.ndarray | None = None  # a world rotation applied to the hand's, or None
        self.plan = self._skills()

    # -- low level ---------------------------------------------------------------------------
    def _action(self, target: np.ndarray, speed: float = 1.0) -> np.ndarray:
        s = self.scene
        a = np.zeros(7)
        a[:3] = (target - s.hand()) / 0.05 * 1.5
        n = np.linalg.norm(a[:3])
        if n > speed:
            a[:3] *= speed / n
        want = _rz(self.yaw) @ self.down
        if self.lean is not None:
            want = self.lean @ want
        a[3:6] = np.clip(_axis_angle(want @ s.hand_rot().T) / 0.5 * 1.5, -1, 1)
        a[6] = self.grip
        return a

    def move(self, target: Callable[[], np.ndarray] | np.ndarray, speed: float = 1.0,
             tol: float = 0.008, budget: int = 80, integral: bool = False
             ) -> Iterator[np.ndarray]:
        """Steer the grip site to `target` until within `tol` metres or `budget` steps. With
        `integral`, once the hand stalls (under STALL_M a step) short of the target touching
        nothing (a hand held up by an object is left alone: pushing on slides it off), the
        error's running sum (KI a step, at most I_MAX metres) is added past the speed cap:
        OSC_POSE leaves a steady error of 2-4 cm where the arm reaches far and high (a bowl on
        the wooden cabinet's top, 0.73 m from the base), which a proportional command capped
        for a gentle descent never closes."""
        acc, last = np.zeros(3), None
        for _ in range(budget):
            t = target() if callable(target) else target
            here = self.scene.hand()
            err = t - here
            if np.linalg.norm(err) < tol:
                return
            a = self._action(t, speed)
            if integral:
                if last is not None and np.linalg.norm(here - last) < STALL_M \
                        and not self.scene.hand_touches():
                    acc = np.clip(acc + KI * err, -I_MAX, I_MAX)
                a[:3] = np.clip(a[:3] + acc / 0.05 * 1.5, -1.0, 1.0)
            last = here
            yield a

    def hold(self, grip: float, steps: int) -> Iterator[np.ndarray]:
        self.grip = grip
        here = self.scene.hand()
        for _ in range(steps):
            yield self._action(here, 0.3)

    # -- skills ------------------------------------------------------------------------------
    def _skills(self) -> Iterator[np.ndarray]:
        # Closing comes last (libero-10 lists "close the drawer" before "put the bowl in it")
        goal = sorted(self.env.goal, key=lambda p: p[0].lower() == "close")
        for pred in goal:
            kind = pred[0].lower()
            if kind in ("on", "in"):
                if kind == "in" and self._closed_drawer(pred[2]):
                    yield from self.open_drawer(pred[2])  # "open the drawer and put ... inside"
                yield from self.pick_place(pred[1], pred[2], kind)
            elif kind in ("turnon", "turnoff"):
                yield from self.turn(pred[1], on=kind == "turnon")
            elif kind == "open":
                yield from self.open_drawer(pred[1])
            elif kind == "close":
                yield from self.close(pred[1])
            else:
                raise NotImplementedError(f"no expert skill for {pred}")

    def _closed_drawer(self, region: str) -> bool:
        """Whether `region` is a drawer's inside (a site that slides with a joint) that is not
        open enough to take an object."""
        site = self.env.raw.object_sites_dict.get(region)
        if site is None or not getattr(site, "joints", None):
            return False
        s = self.scene
        j = s.m.joint(site.joints[0])
        if s.m.jnt_type[j.id] != 2:  # 2: slide
            return False
        props = self.env.raw.fixtures_dict[site.parent_name].object_properties["articulation"]
        opened = float(np.mean(props["default_open_ranges"]))
        q = float(s.d.qpos[s.m.jnt_qposadr[j.id]])
        return abs(opened - q) > 0.5 * abs(opened)

    def _overhead_escape(self, obj: str) -> np.ndarray | None:
        """The shortest xy slide (along x or y, metres) that takes `obj` from under any other
        body's collision geoms within 25 cm above it (an open drawer over a bowl), with 2 cm to
        spare; None when nothing is overhead."""
        s, raw = self.scene, self.env.raw
        lo, hi = s.box(obj)
        boxes = [bounding_box(s.m, s.d, [g]) for n in (*raw.objects_dict, *raw.fixtures_dict)
                 if n != obj for g in s.geoms(n)]
        over = [(a, b) for a, b in boxes if a[2] > hi[2] and a[2] < hi[2] + 0.25
                and (a[:2] < hi[:2]).all() and (b[:2] > lo[:2]).all()]
        if not over:
            return None
        ulo = np.min([a for a, _ in over], axis=0)
        uhi = np.max([b for _, b in over], axis=0)
        moves = [np.array([uhi[0] - lo[0] + 0.02, 0.0]), np.array([ulo[0] - hi[0] - 0.02, 0.0]),
                 np.array([0.0, uhi[1] - lo[1] + 0.02]), np.array([0.0, ulo[1] - hi[1] - 0.02])]
        return min(moves, key=lambda v: float(np.linalg.norm(v)))

    def _drawer_out(self, region: str) -> np.ndarray | None:
        """Unit xy direction in which the drawer holding `region` comes out; None if the region
        is not in a drawer (a site on a slide joint)."""
        site = self.env.raw.object_sites_dict.get(region)
        if site is None or not getattr(site, "joints", None):
            return None
        s = self.scene
        j = s.m.joint(site.joints[0])
        if s.m.jnt_type[j.id] != 2:
            return None
        props = self.env.raw.fixtures_dict[site.parent_name].object_properties["articulation"]
        sign = np.sign(np.mean(props["default_open_ranges"])
                       - np.mean(props["default_close_ranges"]))
        out = s.d.xaxis[j.id][:2] * sign
        return out / max(np.linalg.norm(out), 1e-9)

    def _hand_room(self, site: np.ndarray, closing: np.ndarray, skip: str | tuple[str, ...],
                   fingers: bool = True, dense: bool = False) -> float:
        """Clearance (metres) of the hand's collision box (+-10 cm along the closing direction,
        3-12 cm above the grip site; measured on robosuite's Panda hand) and, with `fingers`,
        of the two open fingers, for the grip site at `site` closing along `closing` (xy)."""
        c = np.array([*closing, 0.0])
        e = np.array([-closing[1], closing[0], 0.0])
        us, vs, ws = ((-0.1, -0.05, 0.0, 0.05, 0.1), (-0.025, 0.035), (0.04, 0.11)) \
            if not dense else (np.linspace(-0.1, 0.1, 9), (-0.025, 0.005, 0.035),
                               (0.04, 0.075, 0.11))  # dense: a drawer's walls are 5 mm thin
        pts = [site + u * c + v * e + [0, 0, w] for u in us for v in vs for w in ws]
        if fingers:
            pts += [site + u * c + [0, 0, w] for u in (-0.05, 0.05) for w in (0.0, 0.04)]
        room = self.scene.clearance(np.array(pts), skip)
        if dense:  # and the hand box against every geom's box: thin walls pierce between points
            corners = np.array([site + u * c + v * e + [0, 0, w] for u in (-0.1, 0.1)
                                for v in (-0.027, 0.037) for w in (0.03, 0.123)])
            room = min(room, self.scene.box_overlap(corners.min(0), corners.max(0), skip))
        return room

    def _room_above(self, hand: np.ndarray, closing: np.ndarray, obj: str,
                    slides: tuple[float, ...] = (0.0,)) -> tuple[float, np.ndarray]:
        """(The hand's room above the grasp on its way down, the xy offset from the grasp of
        the point where it comes down.)

        Before any drawer skill: room 5 and 10 cm over the grasp (a wine rack's slanted panel
        may overhang the object's side), less 1 cm for the arm's sway. After one, an open drawer
        may overhang the object, and the hand's body, 12 cm tall, fits under it only at the
        grasp's height: so the hand may come down beside the grasp, slid along `slides`
        (metres across the closing direction; a rim stays between the open fingers), and
        slide in at the grasp's height; the smallest slide with 1 cm of room 10 cm up, else
        the roomiest. The wrist (a 6 cm square column 12 to 25 cm over the grip site) never
        fits under an overhang."""
        if not self.after_fixture:  # less 1 cm: the arm sways as it comes down at speed
            return min(self._hand_room(hand + [0, 0, h], closing, obj, fingers=False)
                       for h in (0.05, 0.10)) - 0.01, np.zeros(2)
        wrist = self.scene.box_overlap(hand + [-0.03, -0.03, 0.12], hand + [0.03, 0.03, 0.25],
                                       obj)
        across = np.array([-closing[1], closing[0]])
        best = None
        for u in sorted(slides, key=abs):
            off = u * across
            room = min(wrist, self._hand_room(np.array([*(hand[:2] + off), hand[2] + 0.10]),
                                              closing, obj, fingers=False, dense=True))
            if best is None or room > best[0] + 1e-4:
                best = (room, off)
            if room >= 0.01:
                return room, off
        return best

    def _reach_cost(self, *hands: np.ndarray) -> float:
        """Metres beyond comfortable reach (0.74 m in xy from the arm's base, where the Panda
        still lowers a downward-pointing hand to the table) of the farthest grip-site xy."""
        base = self.scene.d.body("robot0_base").xpos[:2]
        return max(0.0, max(float(np.linalg.norm(h[:2] - base)) for h in hands) - 0.74)

    def _grasp(self, obj: str, place_xy: np.ndarray | None = None,
               place_z: float | None = None, target: str | None = None
               ) -> tuple[np.ndarray, float]:
        """(grip-site target at the grasp, yaw of the hand) for picking `obj` and carrying it
        (its centre) to `place_xy` at grip height `place_z`: among the grasps, the one with room
        for the hand (fingers, and the hand's 20 cm wide body, at the grasp and at the place) and
        within reach of the arm."""
        s = self.scene
        lo, hi = s.box(obj)
        centre = 0.5 * (lo + hi)
        axis, narrow = s.narrow_axis(obj)
        height = hi[2] - lo[2]

        raw = self.env.raw
        site = raw.object_sites_dict.get(target) if target else None
        at_skip = (obj, *((target, site.parent_name) if site is not None else (target,)))

        def at_place(hand: np.ndarray, z: float) -> np.ndarray:
            if place_xy is None:
                return hand
            return np.array([*(place_xy + hand[:2] - centre[:2]),
                             z if place_z is None else place_z + (z - lo[2])])

        c = _rz(self.yaw)[:2, :2] @ self.closing0  # as the hand is commanded now
        if narrow <= HAND_OPEN_M:  # across the narrow side, from above, sliding along the long
            z = max(hi[2] - min(0.03, 0.5 * height), lo[2] + FINGER_DOWN_M)
            yaw = self._yaw_for(axis)
            closing = _rz(yaw - self.yaw)[:2, :2] @ c
            along = np.array([-axis[1], axis[0]])
            length = float(np.ptp(s._vertices(obj)[:, :2] @ along))
            half = max(0.0, 0.5 * length - 0.02)  # keep 2 cm of the object between the fingers
            best = None
            for u in sorted({0.0, *np.clip([-0.03, -0.015, 0.015, 0.03], -half, half)},
                            key=abs):
                hand = np.array([*(centre[:2] + u * along), z])
                room = min(self._hand_room(hand, closing, obj),
                           self._hand_room(at_place(hand, z), closing, at_skip, fingers=False),
                           self._room_above(hand, closing, obj)[0])
                score = min(room, 0.015) - 2.0 * self._reach_cost(hand, at_place(hand, z))
                if best is None or score > best[0] + 1e-4:
                    best = (score, hand)
            return best[1], yaw, np.zeros(2)
        # by the rim: the wall between the fingers, fingers closing radially, on the side with
        # the most room for the outer finger and the hand (drawers, cabinets, neighbours), within
        # reach at the grasp and at the place; after a drawer skill, the four diagonal sides too
        # when none of the four straight ones has 1 cm of room (the open drawer on one side, a
        # bottle on another)
        z = max(hi[2] - 0.02, lo[2] + FINGER_DOWN_M)
        best = None
        for turns in ((0.0, np.pi / 2), (np.pi / 4, 3 * np.pi / 4)):
            if best is not None and (best[3] >= 0.01 or not self.after_fixture):
                break
            for turn in turns:
                d = _rz(turn)[:2, :2] @ c
                for side in (d, -d):
                    rim = centre[:2] + side * (0.5 * narrow - 0.012)
                    outer = rim + side * 0.045
                    probe = np.array([[*outer, z], [*outer, z + 0.04], [*rim, z + 0.08],
                                      [*(rim - side * 0.045), z + 0.06]])
                    hand = np.array([*rim, z])
                    above, off = self._room_above(hand, side, obj, RIM_SLIDES)
                    room = min(s.clearance(probe, obj),
                               self._hand_room(hand, side, obj, fingers=False,
                                               dense=self.after_fixture),
                               self._hand_room(at_place(hand, z), side, at_skip, fingers=False),
                               above)
                    # a turn of the hand costs reach: take it only for 1 cm more room; beyond
                    # 3 cm more room is no better
                    score = min(room, 0.03) - (0.01 if turn else 0.0) \
                        - 2.0 * self._reach_cost(hand, at_place(hand, z))
                    if best is None or score > best[0]:
                        best = (score, rim, self.yaw + turn, room, off)
        _, rim, yaw, _, off = best
        return (np.array([rim[0], rim[1], z]), float((yaw + np.pi / 2) % np.pi - np.pi / 2),
                off)

    def _yaw_for(self, axis: np.ndarray) -> float:
        """The hand's yaw (relative to the start) that closes the fingers along `axis`."""
        cur = np.arctan2(self.closing0[1], self.closing0[0])
        want = np.arctan2(axis[1], axis[0])
        d = (want - cur + np.pi / 2) % np.pi - np.pi / 2  # either finger order
        return float(d)

    def _place_target(self, target: str, kind: str) -> tuple[np.ndarray, float]:
        """(xy the object's centre goes to, the surface z it rests on)."""
        s = self.scene
        sites = self.env.raw.object_sites_dict
        if target in sites:
            p = s.d.site(target).xpos.copy()
            # LIBERO's containment box: the site's size turned by its frame, made positive
            half = np.abs(s.d.site(target).xmat.reshape(3, 3) @ s.m.site(target).size)
            out = self._drawer_out(target)
            if kind == "in" and out is not None:
                # an open drawer's box reaches back under the cabinet's top: aim at its front
                # half, the part pulled out
                p[:2] += 0.5 * float(np.abs(half[:2] @ np.abs(out))) * out
            if kind == "in":
                return p[:2], p[2] - half[2]
            return p[:2], p[2]
        return s.pos(target)[:2], float(s.box(target)[1][2])

    def pick_place(self, obj: str, target: str, kind: str) -> Iterator[np.ndarray]:
        s = self.scene
        self.down = self.pointing_down
        xy, surface = self._place_target(target, kind)
        grasp, self.yaw, off = self._grasp(obj, xy, surface + 0.02, target)
        self.lean = self._lean(grasp, obj)
        self.grip = OPEN
        down = grasp + [*off, 0.0]  # where the hand comes down: beside an overhang, if any
        above = down + [0, 0, 0.10]
        if self.after_fixture or self._way_blocked(obj, s.hand(), above):
            yield from self.move(np.array([*above[:2], max(above[2], s.hand()[2])]), tol=0.02,
                                 budget=60)
        yield from self.move(above, tol=0.02, budget=60)
        if off.any():  # down beside the grasp, then in under the overhang
            yield from self.move(down, speed=0.5, tol=0.006, budget=50)
            yield from self.move(grasp, speed=0.3, tol=0.005, budget=40)
        else:
            yield from self.move(grasp, speed=0.5, tol=0.005, budget=50, integral=True)
        yield from self.hold(CLOSE, 12)
        escape = self._overhead_escape(obj) if self.after_fixture else None
        if escape is not None:  # slide out from under it before lifting
            yield from self.move(s.hand() + [0, 0, 0.015], speed=0.5, budget=15)
            yield from self.move(s.hand() + [*escape, 0.0], speed=0.5, budget=40)
        lo, hi = s.box(obj)
        below = s.hand()[2] - lo[2]  # the object's bottom under the grip site
        sites, raw = self.env.raw.object_sites_dict, self.env.raw
        holder = sites[target].parent_name if target in sites else target  # basket, cabinet
        top = s.box(holder)[1][2] if holder in {**raw.objects_dict, **raw.fixtures_dict} \
            else surface
        # over the holder and over anything on the way there (a wine rack beside the stove)
        reach = 0.5 * float(np.max(hi[:2] - lo[:2])) + 0.01  # its radius, for a bowl
        start = s.pos(obj)[:2]
        on_way = self._path_top(obj, start, xy, reach, cap=lo[2] + 0.35)
        clear = max(surface, float(top), on_way) + 0.05 + below
        # what it stands on, if that is the highest thing on the way (a bowl on the wooden
        # cabinet's top): carried at the support's height only until it is off it
        support = self._support(obj)
        rest = max(surface, float(top), self._path_top(obj, start, xy, reach, cap=lo[2] + 0.35,
                                                       skip=support)) + 0.05 + below
        off_support = self._leave_support(obj, support, xy) if rest < clear - 0.02 else None
        # off a support the lift is only what clears it: an arm far out stretches as it rises
        lift = max(clear, s.hand()[2] + (0.04 if off_support is not None else 0.08))
        yield from self.move(np.array([*s.hand()[:2], lift]), tol=0.015, budget=60)
        # an object held by its rim (a plate, a bowl) tilts as it rises: its low edge, not its
        # bottom at the grasp, has to clear the holder
        sag = s.hand()[2] - float(s.box(obj)[0][2]) - below
        if sag > 0.01:
            lift += sag
            below += sag
            yield from self.move(np.array([*s.hand()[:2], lift]), tol=0.015, budget=40)

        if off_support is not None:  # off the support at its height, then down the slope
            low = lift - (clear - rest)
            yield from self.move(lambda: np.array([*(off_support - (s.pos(obj)[:2]
                                                                    - s.hand()[:2])), lift]),
                                 tol=0.02, budget=60)
            lift = low

        def over() -> np.ndarray:
            return np.array([*(xy - (s.pos(obj)[:2] - s.hand()[:2])), lift])

        yield from self.move(over, budget=120)
        offset = s.pos(obj)[:2] - s.hand()[:2]
        release = np.array([*(xy - offset), surface + below + 0.02])
        # down at full speed to 5 cm over the release, then slowly (a carry over a tall
        # neighbour starts 25 cm up)
        yield from self.move(release + [0, 0, 0.05], tol=0.01, budget=40)
        yield from self.move(release, speed=0.5, budget=40)
        yield from self.hold(OPEN, 10)
        yield from self.move(s.hand() + [0, 0, 0.08], budget=30)
        self.lean = None

    def _wrist_box(self, hand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) world box round the wrist (the Panda's link 6 collision mesh) for an upright
        hand with its grip site at `hand`: measured on robosuite's Panda along the xy direction
        u from the arm's base to the hand, it spans u in [-13, +5.5] cm, 6 cm either side of u,
        and 14-29 cm over the grip site."""
        base = self.scene.d.body("robot0_base").xpos[:2]
        u = hand[:2] - base
        u = u / max(float(np.linalg.norm(u)), 1e-9)
        v = np.array([-u[1], u[0]])
        xy = np.array([hand[:2] + a * u + b * v for a in (-0.13, 0.055) for b in (-0.06, 0.06)])
        return (np.array([*xy.min(0), hand[2] + 0.14]), np.array([*xy.max(0), hand[2] + 0.29]))

    def _lean(self, grasp: np.ndarray, obj: str) -> np.ndarray | None:
        """After a drawer skill, the rotation (world, [3, 3]) that leans the hand back by
        LEAN_RAD, fingertips forward and wrist towards the arm's base, where the upright
        wrist at `grasp` would overlap something (the open drawer's wall beside the bowl, on
        which link 6 rests 4 cm over the grasp); None otherwise. The tilt is about the axis
        across the base-to-grasp line, so a rim grasp closing along it keeps its pads square."""
        if not self.after_fixture or self.scene.box_overlap(*self._wrist_box(grasp), obj) >= 0:
            return None
        u = grasp[:2] - self.scene.d.body("robot0_base").xpos[:2]
        u = u / max(float(np.linalg.norm(u)), 1e-9)
        return _rotation(np.array([u[1], -u[0], 0.0]), LEAN_RAD)

    def _support(self, obj: str) -> tuple[str, ...]:
        """The objects and fixtures `obj` stands on: those with a collision geom under its
        footprint whose top is within 2 cm of its bottom."""
        s, raw = self.scene, self.env.raw
        lo, hi = s.box(obj)
        out = []
        for name in (*raw.objects_dict, *raw.fixtures_dict):
            if name == obj:
                continue
            for g in s.geoms(name):
                a, b = bounding_box(s.m, s.d, [g])
                if abs(b[2] - lo[2]) < 0.02 and (a[:2] < hi[:2]).all() and (b[:2] > lo[:2]).all():
                    out.append(name)
                    break
        return tuple(out)

    def _leave_support(self, obj: str, support: tuple[str, ...], xy: np.ndarray
                       ) -> np.ndarray | None:
        """The first point (xy of the object's centre, 2 cm steps) on the straight way from
        where `obj` stands to `xy` at which its footprint, with 3 cm to spare, is off every
        support's bounding box; None if there is no support or the way never leaves it."""
        s = self.scene
        if not support:
            return None
        lo, hi = s.box(obj)
        half = 0.5 * (hi[:2] - lo[:2]) + 0.03
        boxes = [s.box(n) for n in support]
        start = s.pos(obj)[:2]
        n = max(2, int(np.ceil(np.linalg.norm(xy - start) / 0.02)) + 1)
        for p in np.linspace(start, xy, n):
            if all(((p + half) < a[:2]).any() or ((p - half) > b[:2]).any() for a, b in boxes):
                return p
        return None

    def _way_blocked(self, obj: str, hand: np.ndarray, above: np.ndarray) -> bool:
        """Whether the straight way from `hand` down to `above` (over the grasp of `obj`)
        passes within WAY_M of something, lower than the hand, whose top stands less than
        WAY_CLEAR_M under the way's end: then the hand goes at its own height first."""
        return self._path_top(obj, hand[:2], above[:2], WAY_M, cap=hand[2]) \
            > above[2] - WAY_CLEAR_M

    def _path_top(self, obj: str, start: np.ndarray, stop: np.ndarray, reach: float,
                  cap: float, skip: tuple[str, ...] = ()) -> float:
        """The highest top (world z, metres) of the other objects' and fixtures' collision
        geoms that come within `reach` metres of the straight path from `start` to `stop`
        (xy), measured to the geom itself at four heights from its bottom to its top (a
        turned panel's bounding box reaches far wider than the panel), leaving out those
        whose top is above `cap` (what a carry does not go over) and those named in `skip`;
        -inf if none."""
        s, raw = self.scene, self.env.raw
        n = max(2, int(np.ceil(np.linalg.norm(stop - start) / 0.02)) + 1)
        path = np.linspace(start, stop, n)
        plo, phi = path.min(0) - reach, path.max(0) + reach
        best = -np.inf
        for name in (*raw.objects_dict, *raw.fixtures_dict):
            if name == obj or name in skip:
                continue
            for g in s.geoms(name):
                a, b = bounding_box(s.m, s.d, [g])
                if b[2] > cap or b[2] <= best or (a[:2] > phi).any() or (b[:2] < plo).any():
                    continue
                pts = np.array([[*p, z] for z in np.linspace(a[2], b[2], 4) for p in path])
                if (surface_distance(s.m, s.d, [g], pts, signed=True) < reach).any():
                    best = float(b[2])
        return best

    def _arc(self, centre: np.ndarray, radius: float, z: float, start: float, stop: float
             ) -> Iterator[np.ndarray]:
        """Carry the grip site round a vertical axis through `centre` (xy), at `radius` and
        height `z`, from angle `start` to `stop` (radians), in 0.15 rad steps."""
        n = max(1, int(np.ceil(abs(stop - start) / 0.15)))
        for phi in np.linspace(start, stop, n + 1)[1:]:
            p = np.array([*(centre[:2] + radius * np.array([np.cos(phi), np.sin(phi)])), z])
            yield from self.move(p, speed=0.8, tol=0.006, budget=12)

    def turn(self, stove: str, on: bool) -> Iterator[np.ndarray]:
        """Sweep the closed fingers round the knob's vertical axis, pushing its handle (the
        bar that stands above the burner: the geoms within 2 cm of the knob body's top) from
        behind, until the joint is well past LIBERO's on threshold (0.5 rad) or back to 0."""
        s = self.scene
        knob = f"{stove}_button"
        j = s.m.joint(knob)
        axis_pt = s.d.xanchor[j.id].copy()
        q = float(s.d.qpos[s.m.jnt_qposadr[j.id]])
        sign = float(np.sign(s.d.xaxis[j.id][2]) or 1.0)  # joint angle -> world angle
        bid = s.m.body(knob).id
        gs = [g for g in range(s.m.ngeom) if s.m.geom_bodyid[g] == bid and s.m.geom_group[g] == 0]
        tops = np.array([bounding_box(s.m, s.d, [g])[1][2] for g in gs])
        bar = [g for g, t in zip(gs, tops, strict=True) if t > tops.max() - 0.02]
        radii = [float(np.linalg.norm(s.d.geom_xpos[g][:2] - axis_pt[:2])) for g in bar]
        end = bar[int(np.argmax(radii))]
        tip = s.d.geom_xpos[end][:2] - axis_pt[:2]
        theta = float(np.arctan2(tip[1], tip[0]))
        top = float(bounding_box(s.m, s.d, [end])[1][2])
        z = top - 0.008 + FINGER_DOWN_M  # the fingertips 8 mm below the bar's top
        # the grip site 1 cm beyond the bar's end: the closed fingers (5 cm long along the
        # radius) then reach in to 1.5 cm from the axis, clear of the knob's wide hub
        radius = max(radii) + 0.01
        # the fingers close along the radius, so their thin side (2.2 cm; closed, the pair is
        # 5 cm long along the closing direction) leads: the hand trails the bar by about 0.7 rad
        turn = sign * ((0.9 - q) if on else -(q + 0.1))  # world radians the bar has to go
        d = float(np.sign(turn))
        start, stop = theta - d * 1.3, theta + turn + d * 0.75
        yield from self._sweep(axis_pt, radius, z, start, stop,
                               np.array([np.cos(theta), np.sin(theta)]), above=0.06, tol=0.006)

    def _sweep(self, axis_pt: np.ndarray, radius: float, z: float, start: float, stop: float,
               facing: np.ndarray, above: float, tol: float) -> Iterator[np.ndarray]:
        """Fingers closed, hand down and turned to `facing` (xy): come down `above` metres over
        the point at angle `start` on the circle of `radius` round `axis_pt` at height z, sweep
        the arc to `stop` (world radians), and lift clear (knob turns, door closes)."""
        s = self.scene
        self.grip, self.down = CLOSE, self.pointing_down
        self.yaw = self._yaw_for(facing)
        first = np.array([*(axis_pt[:2] + radius * np.array([np.cos(start), np.sin(start)])), z])
        yield from self.move(first + [0, 0, above], budget=100)
        yield from self.move(first, speed=0.5, tol=tol, budget=40)
        yield from self._arc(axis_pt, radius, z, start, stop)
        yield from self.move(s.hand() + [0, 0, 0.08], budget=30)

    def close(self, target: str) -> Iterator[np.ndarray]:
        """Close a drawer (a region on a sliding joint) by pushing its handle in with the
        fingers closed and the hand level (pitched, `_push_shut`, for a handle too low over the
        table for the level hand's body), or a hinged door (an object's joint) by sweeping the
        fingers round its hinge against the door's far edge."""
        s = self.scene
        raw = self.env.raw
        site = raw.object_sites_dict.get(target)
        if site is not None and site.joints:
            owner, jname = site.parent_name, site.joints[0]
        else:
            owner = target
            (jname,) = {**raw.objects_dict, **raw.fixtures_dict}[target].joints[:1]
        j = s.m.joint(jname)
        props = {**raw.objects_dict, **raw.fixtures_dict}[owner].object_properties[
            "articulation"]
        closed = float(np.mean(props["default_close_ranges"]))
        q = float(s.d.qpos[s.m.jnt_qposadr[j.id]])
        bid = int(s.m.jnt_bodyid[j.id])
        gs = [g for g in range(s.m.ngeom) if s.m.geom_bodyid[g] == bid and s.m.geom_group[g] == 0]
        if s.m.jnt_type[j.id] == 2:  # slide: a drawer
            opened = float(np.mean(props["default_open_ranges"]))
            out = s.d.xaxis[j.id].copy() * np.sign(opened - closed)
            out[2] = 0.0
            out /= np.linalg.norm(out)
            handle = s.d.geom_xpos[gs[int(np.argmax([s.d.geom_xpos[g][:2] @ out[:2]
                                                      for g in gs]))]].copy()
            if self._too_low(handle, owner):
                yield from self._push_shut(handle, out, abs(q - closed) + 0.01)
                return
            self.down, self.yaw, self.grip = self._level(out), 0.0, CLOSE
            yield from self.move(handle + 0.12 * out, budget=120, tol=0.01)
            yield from self.move(handle + 0.02 * out, speed=0.5, tol=0.008, budget=40)
            yield from self.move(handle - (abs(q - closed) + 0.01) * out, speed=0.5, budget=80)
            yield from self.move(s.hand() + 0.10 * out, budget=30)
            yield from self._point_down()
            return
        # hinge: push the door's far edge round the axis, from its outer side
        axis_pt = s.d.xanchor[j.id].copy()
        sign = float(np.sign(s.d.xaxis[j.id][2]) or 1.0)
        radii = [float(np.linalg.norm(s.d.geom_xpos[g][:2] - axis_pt[:2])) for g in gs]
        end = gs[int(np.argmax(radii))]
        hi = bounding_box(s.m, s.d, gs)[1]
        tip = s.d.geom_xpos[end][:2] - axis_pt[:2]
        theta = float(np.arctan2(tip[1], tip[0]))
        turn = sign * (closed - q)
        d = float(np.sign(turn)) or 1.0
        radius = 0.8 * max(radii)
        z = hi[2] - 0.03
        start, stop = theta - d * 0.5, theta + turn + d * 0.15
        yield from self._sweep(axis_pt, radius, z, start, stop,
                               np.array([-np.sin(theta), np.cos(theta)]), above=0.08, tol=0.01)

    def open_drawer(self, region: str) -> Iterator[np.ndarray]:
        """Grasp the drawer's handle bar with the hand level (fingers closing vertically) and
        pull it out along its joint; a handle too low over the table for the level hand's body
        is dragged instead (`_drag_open`)."""
        s = self.scene
        (jname,) = self.env.raw.object_sites_dict[region].joints
        j = s.m.joint(jname)
        parent = self.env.raw.object_sites_dict[region].parent_name
        props = self.env.raw.fixtures_dict[parent].object_properties["articulation"]
        opened = float(np.mean(props["default_open_ranges"]))
        q = s.d.qpos[s.m.jnt_qposadr[j.id]]
        out = s.d.xaxis[j.id].copy() * np.sign(opened - q)  # the way the drawer comes out
        out[2] = 0.0
        out /= np.linalg.norm(out)
        bid = int(s.m.jnt_bodyid[j.id])
        gs = [g for g in range(s.m.ngeom) if s.m.geom_bodyid[g] == bid and s.m.geom_group[g] == 0]
        handle = s.d.geom_xpos[gs[int(np.argmax([s.d.geom_xpos[g][:2] @ out[:2]
                                                  for g in gs]))]].copy()
        if self._too_low(handle, parent):
            bar = gs[int(np.argmax([s.d.geom_xpos[g][:2] @ out[:2] for g in gs]))]
            yield from self._drag_open(bar, out, j, abs(opened - q) + 0.005)
            return
        self.down, self.yaw, self.grip = self._level(out), 0.0, OPEN
        far = handle + 0.08 * out
        here = s.hand()
        if self._level_way_blocked(parent, here, far):
            yield from self.move(np.array([*far[:2], max(here[2], far[2])]), budget=80,
                                 tol=0.02)
        yield from self.move(far, budget=120, tol=0.01)
        # the grip site 6 mm behind the bar's centre: the pads close on the whole bar
        yield from self.move(handle - 0.006 * out, speed=0.5, tol=0.006, budget=60)
        yield from self.hold(CLOSE, 12)
        # to the middle of the open range (its joint limit is just beyond: a target past it
        # would only stall)
        distance = abs(opened - q) + 0.005
        yield from self.move(handle + distance * out, speed=0.5, tol=0.012, budget=80)
        yield from self.hold(OPEN, 8)
        yield from self.move(s.hand() + 0.08 * out, budget=30)
        # up above the cabinet, so that the next skill's path does not push the drawer back
        top = float(s.box(parent)[1][2])
        yield from self.move(np.array([*s.hand()[:2], max(s.hand()[2], top) + 0.10]),
                             tol=0.02, budget=40)
        yield from self._point_down()
        self.after_fixture = True

    def _too_low(self, handle: np.ndarray, cabinet: str) -> bool:
        """Whether the level hand's body (LEVEL_BODY_M under its grip site) at `handle` would
        go within 2 cm of, or under, what `cabinet` stands on (its lowest point)."""
        return bool(handle[2] - LEVEL_BODY_M < self.scene.box(cabinet)[0][2] - 0.02)

    def _pitched(self, out: np.ndarray) -> np.ndarray:
        """Point the closed fingers PITCH_RAD from straight down towards a drawer that comes
        out along `out` (xy), closing along its handle's bar; returns the fingers' direction."""
        self.down, self.grip = self.pointing_down, CLOSE
        self.yaw = self._yaw_for(np.array([-out[1], out[0]]))
        self.lean = _rotation(np.cross([out[0], out[1], 0.0], [0.0, 0.0, 1.0]), -PITCH_RAD)
        return self.lean @ np.array([0.0, 0.0, -1.0])

    def _push_shut(self, handle: np.ndarray, out: np.ndarray, distance: float
                   ) -> Iterator[np.ndarray]:
        """Push a low drawer `distance` metres shut, the pitched fingertips (`_pitched`) on the
        front of its handle's bar: a level hand's body would go into the table, and an
        upright one's would meet the handle above it as the drawer goes in."""
        s = self.scene
        fingers = self._pitched(out)
        out3 = np.array([out[0], out[1], 0.0])
        site = handle + 0.02 * out3 - TIP_M * fingers
        yield from self.move(site - 0.10 * fingers + [0, 0, 0.05], budget=100, tol=0.01)
        yield from self.move(site, speed=0.5, tol=0.006, budget=50)
        yield from self.move(site - (distance + 0.02) * out3, speed=0.5, budget=80)
        yield from self.move(s.hand() + 0.06 * out3 + [0, 0, 0.08], budget=30)
        self.lean = None
        yield from self._point_down()

    def _drag_open(self, bar: int, out: np.ndarray, joint: Any, distance: float
                   ) -> Iterator[np.ndarray]:
        """Drag a low drawer open by friction (PITCH_RAD, PRESS_M, LEAD_M): closed fingers
        pitched towards the cabinet, pressed into the top of its handle's bar (geom `bar`),
        pulled `distance` metres along `out`."""
        s = self.scene
        handle = s.d.geom_xpos[bar].copy()
        lo, hi = bounding_box(s.m, s.d, [bar])
        out3 = np.array([out[0], out[1], 0.0])
        along = np.array([-out[1], out[0]])
        fingers = self._pitched(out)  # down and into the cabinet
        depth = float(np.abs(hi[:2] - lo[:2]) @ np.abs(out[:2]))
        tips = np.array([*(handle[:2] - (0.5 * depth - 0.004) * out[:2]), hi[2] + 0.002])
        site = tips - TIP_M * fingers
        yield from self.move(site - 0.10 * fingers + 0.05 * out3 + [0, 0, 0.05], budget=100,
                             tol=0.01)
        yield from self.move(site - 0.05 * fingers, speed=0.6, tol=0.008, budget=60)
        yield from self.move(site, speed=0.3, tol=0.004, budget=40)
        yield from self.move(site - [0, 0, PRESS_M], speed=0.3, tol=0.003, budget=20)
        adr = s.m.jnt_qposadr[joint.id]
        start = float(s.d.qpos[adr])
        for _ in range(30):
            if abs(float(s.d.qpos[adr]) - start) >= distance:
                break
            h = s.hand()
            across = float((handle[:2] - h[:2]) @ along)  # stay over the bar's middle
            ahead = h[:2] + LEAD_M * out[:2] + across * along
            yield from self.move(np.array([*ahead, site[2] - PRESS_M]), speed=1.0, tol=0.001,
                                 budget=3)
        yield from self.move(s.hand() + 0.05 * out3 + [0, 0, 0.10], budget=40, tol=0.02)
        self.lean = None
        yield from self._point_down()
        self.after_fixture = True

    def _level_way_blocked(self, cabinet: str, hand: np.ndarray, far: np.ndarray) -> bool:
        """Whether the level hand's body (LEVEL_BODY_M under its grip site) would sweep
        something, lower than the hand, on the straight way from `hand` to `far` (in front of
        a handle of `cabinet`, which is left out)."""
        return self._path_top(cabinet, hand[:2], far[:2], WAY_M, cap=hand[2]) \
            > far[2] - LEVEL_BODY_M - 0.01

    def _level(self, out: np.ndarray) -> np.ndarray:
        """The level hand facing a drawer that comes out along `out` (xy): approach axis
        towards the cabinet, fingers (the hand's x axis) closing vertically, of the two such
        frames the one a quarter turn from pointing down (the other is a half turn, which the
        wrist may not make)."""
        z_axis = np.array([-out[0], -out[1], 0.0])
        frames = [np.stack([x, np.cross(z_axis, x), z_axis], axis=1)
                  for x in (np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))]
        return min(frames, key=lambda f: float(np.linalg.norm(
            _axis_angle(f @ self.pointing_down.T))))

    def _point_down(self, steps: int = 15) -> Iterator[np.ndarray]:
        """Turn the hand back to pointing down, holding its place (a level hand that turns
        while it travels swings the arm about)."""
        if np.allclose(self.down, self.pointing_down):
            return
        self.down = self.pointing_down
        yield from self.hold(self.grip, steps)

    def get_action(self, obs: np.ndarray) -> np.ndarray:
        try:
            return next(self.plan)
        except StopIteration:
            return self._action(self.scene.hand(), 0.3)


def make_expert(env: Any, seed: int = 0) -> Expert:
    return Expert(env, seed)
