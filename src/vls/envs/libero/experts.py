"""Scripted LIBERO experts from privileged simulator state, for collecting demonstrations only.

A plan is read from the task's BDDL goal (`env.goal`), one skill per predicate:
  (on A B) / (in A region)   pick A, carry it over B's body or the region's site, lower, release
  (open R) / (close R)       grasp the drawer's handle and slide it along its joint
  (turnon S) / (turnoff S)   push the stove knob round with closed fingers
Skills read object poses and sizes from the simulator (collision geoms' bounding boxes), never
the images. Grasps: objects narrower than the open hand are taken across their narrow side from
above; wider ones (bowls, plates) by the rim, one finger inside. Motion: a proportional
controller on the grip site in world metres (OSC_POSE: a[:3] = 1 -> 5 cm), the hand kept
pointing down at the grasp's yaw (a[3:6] = axis-angle error / 0.5 rad), speed capped near
contact. A skill that runs past its step budget moves on; success is only the env's own check.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from vls.envs.geometry import bounding_box

OPEN, CLOSE = -1.0, 1.0
HAND_OPEN_M = 0.075  # the widest object the open Panda hand takes across (it opens 8 cm)
FINGER_DOWN_M = 0.012  # the fingertips reach this far below the grip site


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


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class Scene:
    """Privileged geometry of a LIBERO env: object boxes, sites, joints, the hand."""

    def __init__(self, env: Any) -> None:
        self.env, self.m, self.d = env, env.model, env.data
        self.robot = env.raw.robots[0]
        self._geoms: dict[str, list[int]] = {}

    def hand(self) -> np.ndarray:
        return self.d.site_xpos[self.robot.eef_site_id].copy()

    def hand_rot(self) -> np.ndarray:
        return self.d.site_xmat[self.robot.eef_site_id].reshape(3, 3).copy()

    def root(self, name: str) -> str:
        raw = self.env.raw
        return {**raw.objects_dict, **raw.fixtures_dict}[name].root_body

    def geoms(self, name: str) -> list[int]:
        """Collision geoms (group 0) of an object's body tree."""
        if name not in self._geoms:
            rid = self.m.body(self.root(name)).id
            out = []
            for g in range(self.m.ngeom):
                b = int(self.m.geom_bodyid[g])
                while b and b != rid:
                    b = int(self.m.body_parentid[b])
                if b == rid and self.m.geom_group[g] == 0:
                    out.append(g)
            self._geoms[name] = out
        return self._geoms[name]

    def box(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return bounding_box(self.m, self.d, self.geoms(name))

    def pos(self, name: str) -> np.ndarray:
        return self.d.body(self.root(name)).xpos.copy()

    def narrow_axis(self, name: str) -> tuple[np.ndarray, float]:
        """(unit xy direction of the object's narrow horizontal side, its width in metres):
        the object's vertices measured along its body's own x and y axes."""
        rot = self.d.body(self.root(name)).xmat.reshape(3, 3)
        axes = [a / max(np.linalg.norm(a), 1e-9) for a in (rot[:2, 0], rot[:2, 1])]
        verts = self._vertices(name)
        widths = [float(np.ptp(verts[:, :2] @ a)) for a in axes]
        i = int(np.argmin(widths))
        return axes[i], widths[i]

    def _vertices(self, name: str) -> np.ndarray:
        from vls.envs.geometry import _mesh

        out = []
        for g in self.geoms(name):
            if self.m.geom_type[g] == 7:  # mesh
                out.append(_mesh(self.m, self.d, g)[0])
            else:
                lo, hi = bounding_box(self.m, self.d, [g])
                out.append(np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                     for z in (lo[2], hi[2])]))
        return np.concatenate(out)

    def clearance(self, points: np.ndarray, skip: str) -> float:
        """The smallest distance (metres) from the points to any other object's or fixture's
        collision geoms."""
        from vls.envs.geometry import surface_distance

        raw = self.env.raw
        geoms = [g for n in (*raw.objects_dict, *raw.fixtures_dict) if n != skip
                 for g in self.geoms(n)]
        return float(surface_distance(self.m, self.d, geoms, points).min())

    def closing_dir(self) -> np.ndarray:
        """Unit xy direction along which the fingers close, now."""
        v = (self.d.body("gripper0_leftfinger").xpos - self.d.body("gripper0_rightfinger").xpos)
        return v[:2] / max(np.linalg.norm(v[:2]), 1e-9)


class Expert:
    """`.get_action(obs) -> [7]`: runs the plan's skills in order, then holds still."""

    def __init__(self, env: Any, seed: int = 0) -> None:
        self.env, self.scene = env, Scene(env)
        self.down = self.scene.hand_rot()  # the start orientation: pointing down
        self.yaw = 0.0
        self.grip = OPEN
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
        a[3:6] = np.clip(_axis_angle(want @ s.hand_rot().T) / 0.5 * 1.5, -1, 1)
        a[6] = self.grip
        return a

    def move(self, target: Callable[[], np.ndarray] | np.ndarray, speed: float = 1.0,
             tol: float = 0.008, budget: int = 80) -> Iterator[np.ndarray]:
        for _ in range(budget):
            t = target() if callable(target) else target
            if np.linalg.norm(t - self.scene.hand()) < tol:
                return
            yield self._action(t, speed)

    def hold(self, grip: float, steps: int) -> Iterator[np.ndarray]:
        self.grip = grip
        here = self.scene.hand()
        for _ in range(steps):
            yield self._action(here, 0.3)

    # -- skills ------------------------------------------------------------------------------
    def _skills(self) -> Iterator[np.ndarray]:
        for pred in self.env.goal:
            kind = pred[0].lower()
            if kind in ("on", "in"):
                yield from self.pick_place(pred[1], pred[2], kind)
            elif kind in ("turnon", "turnoff"):
                yield from self.turn(pred[1], on=kind == "turnon")
            elif kind == "open":
                yield from self.open_drawer(pred[1])
            else:
                raise NotImplementedError(f"no expert skill for {pred}")

    def _grasp(self, obj: str) -> tuple[np.ndarray, float]:
        """(grip-site target at the grasp, yaw of the hand) for picking `obj`."""
        s = self.scene
        lo, hi = s.box(obj)
        centre = 0.5 * (lo + hi)
        axis, narrow = s.narrow_axis(obj)
        height = hi[2] - lo[2]
        if narrow <= HAND_OPEN_M:  # across the narrow side, from above
            z = max(hi[2] - min(0.03, 0.5 * height), lo[2] + FINGER_DOWN_M)
            return np.array([centre[0], centre[1], z]), self._yaw_for(axis)
        # by the rim: the wall between the fingers, fingers closing radially, on the side with
        # the most room for the outer finger and the hand (drawers, cabinets, neighbours)
        z = max(hi[2] - 0.02, lo[2] + FINGER_DOWN_M)
        c = s.closing_dir()
        best = None
        for turn in (0.0, np.pi / 2):
            d = _rz(turn)[:2, :2] @ c
            for side in (d, -d):
                rim = centre[:2] + side * (0.5 * narrow - 0.012)
                outer = rim + side * 0.045
                probe = np.array([[*outer, z], [*outer, z + 0.04], [*rim, z + 0.08],
                                  [*(rim - side * 0.045), z + 0.06]])
                # a quarter turn of the hand costs reach: take it only for 1 cm more room
                room = s.clearance(probe, obj) - (0.01 if turn else 0.0)
                if best is None or room > best[0]:
                    best = (room, rim, self.yaw + turn)
        _, rim, yaw = best
        return np.array([rim[0], rim[1], z]), float((yaw + np.pi / 2) % np.pi - np.pi / 2)

    def _yaw_for(self, axis: np.ndarray) -> float:
        """The hand's yaw (relative to the start) that closes the fingers along `axis`."""
        c = self.scene.closing_dir()
        cur = np.arctan2(c[1], c[0]) - self.yaw
        want = np.arctan2(axis[1], axis[0])
        d = (want - cur + np.pi / 2) % np.pi - np.pi / 2  # either finger order
        return float(d)

    def _place_target(self, target: str, kind: str) -> tuple[np.ndarray, float]:
        """(xy the object's centre goes to, the surface z it rests on)."""
        s = self.scene
        sites = self.env.raw.object_sites_dict
        if target in sites:
            p = s.d.site(target).xpos.copy()
            size = s.m.site(target).size
            if kind == "in":
                return p[:2], p[2] - size[2]
            return p[:2], p[2]
        return s.pos(target)[:2], float(s.box(target)[1][2])

    def pick_place(self, obj: str, target: str, kind: str) -> Iterator[np.ndarray]:
        s = self.scene
        grasp, self.yaw = self._grasp(obj)
        self.grip = OPEN
        above = grasp + [0, 0, 0.10]
        yield from self.move(above, tol=0.02, budget=60)
        yield from self.move(grasp, speed=0.5, tol=0.005, budget=50)
        yield from self.hold(CLOSE, 12)
        lo, _ = s.box(obj)
        below = s.hand()[2] - lo[2]  # the object's bottom under the grip site
        xy, surface = self._place_target(target, kind)
        sites, raw = self.env.raw.object_sites_dict, self.env.raw
        holder = sites[target].parent_name if target in sites else target  # basket, cabinet
        top = s.box(holder)[1][2] if holder in {**raw.objects_dict, **raw.fixtures_dict} \
            else surface
        clear = max(surface, float(top)) + 0.05 + below
        lift = max(clear, s.hand()[2] + 0.08)
        yield from self.move(np.array([*s.hand()[:2], lift]), tol=0.015, budget=60)
        offset = s.pos(obj)[:2] - s.hand()[:2]  # measured once lifted: after any slip

        def over() -> np.ndarray:
            return np.array([*(xy - (s.pos(obj)[:2] - s.hand()[:2])), lift])

        yield from self.move(over, budget=120)
        offset = s.pos(obj)[:2] - s.hand()[:2]
        yield from self.move(np.array([*(xy - offset), surface + below + 0.02]), speed=0.5,
                             budget=60)
        yield from self.hold(OPEN, 10)
        yield from self.move(s.hand() + [0, 0, 0.08], budget=30)

    def turn(self, stove: str, on: bool) -> Iterator[np.ndarray]:
        """Push the knob's far end round its vertical axis with closed fingers."""
        s = self.scene
        knob = f"{stove}_button"
        j = s.m.joint(knob)
        axis_pt = s.d.xanchor[j.id].copy()
        bid = s.m.body(knob).id
        gs = [g for g in range(s.m.ngeom) if s.m.geom_bodyid[g] == bid and s.m.geom_group[g] == 0]
        r = [s.d.geom_xpos[g][:2] - axis_pt[:2] for g in gs]
        end = gs[int(np.argmax([np.linalg.norm(v) for v in r]))]
        hi = bounding_box(s.m, s.d, gs)[1]
        tip = s.d.geom_xpos[end].copy()
        radial = tip[:2] - axis_pt[:2]
        tangent = np.array([-radial[1], radial[0]]) / max(np.linalg.norm(radial), 1e-9)
        if not on:
            tangent = -tangent
        z = hi[2] - 0.005 + FINGER_DOWN_M
        self.grip, self.yaw = CLOSE, self._yaw_for(tangent)  # the fingers' flat side leads
        start = np.array([*(tip[:2] - 0.035 * tangent), z])
        yield from self.move(start + [0, 0, 0.06], budget=100)
        yield from self.move(start, speed=0.5, tol=0.006, budget=50)
        yield from self.move(np.array([*(tip[:2] + 0.05 * tangent), z]), speed=0.4, budget=60)
        yield from self.move(s.hand() + [0, 0, 0.08], budget=30)

    def open_drawer(self, region: str) -> Iterator[np.ndarray]:
        """Grasp the drawer's handle bar with the hand level (fingers closing vertically) and
        pull it out along its joint."""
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
        z_axis = -out  # approach: towards the cabinet
        x_axis = np.array([0.0, 0.0, 1.0])  # fingers close vertically
        level = np.stack([x_axis, np.cross(z_axis, x_axis), z_axis], axis=1)
        self.down, self.yaw, self.grip = level, 0.0, OPEN
        far = handle + 0.15 * out
        yield from self.move(far, budget=120, tol=0.01)
        yield from self.move(handle + 0.005 * out, speed=0.4, tol=0.006, budget=60)
        yield from self.hold(CLOSE, 12)
        distance = abs(opened - q) + 0.02
        yield from self.move(handle + distance * out, speed=0.4, budget=100)
        yield from self.hold(OPEN, 8)
        yield from self.move(s.hand() + 0.08 * out, budget=30)

    def get_action(self, obs: np.ndarray) -> np.ndarray:
        try:
            return next(self.plan)
        except StopIteration:
            return self._action(self.scene.hand(), 0.3)


def make_expert(env: Any, seed: int = 0) -> Expert:
    return Expert(env, seed)
