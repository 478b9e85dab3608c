"""Privileged geometry of a LIBERO scene, read from the simulator for the scripted experts
(`vls.envs.libero.experts`): objects' and fixtures' collision boxes and vertices, the
clearance of points and boxes from everything else, and the hand (grip site, rotation, contact,
closing direction). Never what a steered method reads."""

from __future__ import annotations

from typing import Any

import numpy as np

from vls.envs.geometry import bounding_box, surface_distance


class Scene:
    """Privileged geometry of a LIBERO env: object boxes, sites, joints, the hand."""

    def __init__(self, env: Any) -> None:
        self.env, self.m, self.d = env, env.model, env.data
        self.robot = env.raw.robots[0]
        self._geoms: dict[str, list[int]] = {}
        self._hand_geoms = {g for g in range(self.m.ngeom)
                            if self.m.body(int(self.m.geom_bodyid[g])).name.startswith("gripper0")}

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

    def clearance(self, points: np.ndarray, skip: str | tuple[str, ...]) -> float:
        """The smallest distance (metres) from the points to any other object's or fixture's
        collision geoms; negative inside one. Mesh distances are unsigned and many objects are
        hollow shells of boxes (cans, bottles): a point inside a mesh's bounding box, or inside
        a movable object's bounding box, counts as inside, as deep as its distance to the box's
        nearest face."""
        raw = self.env.raw
        skip = (skip,) if isinstance(skip, str) else skip
        names = [n for n in (*raw.objects_dict, *raw.fixtures_dict) if n not in skip]
        geoms = [g for n in names for g in self.geoms(n)]
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        best = float(surface_distance(self.m, self.d, geoms, p, signed=True).min())
        boxes = [bounding_box(self.m, self.d, [g]) for g in geoms if self.m.geom_type[g] == 7]
        boxes += [self.box(n) for n in names if n in raw.objects_dict]
        for lo, hi in boxes:
            depth = np.minimum(p - lo, hi - p).min(axis=1)
            if (depth > 0).any():
                best = min(best, -float(depth.max()))
        return best

    def box_overlap(self, lo: np.ndarray, hi: np.ndarray, skip: str | tuple[str, ...]) -> float:
        """Minus the deepest overlap (metres, along the axis where it is shallowest) of the
        box [lo, hi] with any other object's or fixture's collision-geom bounding box; +inf
        when it overlaps none."""
        raw = self.env.raw
        skip = (skip,) if isinstance(skip, str) else skip
        worst = np.inf
        for n in (*raw.objects_dict, *raw.fixtures_dict):
            if n in skip:
                continue
            for g in self.geoms(n):
                a, b = bounding_box(self.m, self.d, [g])
                depth = float(np.min(np.minimum(hi, b) - np.maximum(lo, a)))
                if depth > 0:
                    worst = min(worst, -depth)
        return worst

    def hand_touches(self) -> bool:
        """Whether any of the hand's or fingers' geoms is in contact with something now."""
        return any(int(c.geom1) in self._hand_geoms or int(c.geom2) in self._hand_geoms
                   for c in self.d.contact[: self.d.ncon])

    def closing_dir(self) -> np.ndarray:
        """Unit xy direction along which the fingers close, now."""
        v = (self.d.body("gripper0_leftfinger").xpos - self.d.body("gripper0_rightfinger").xpos)
        return v[:2] / max(np.linalg.norm(v[:2]), 1e-9)
