"""Ground truth for grounding: an object's geoms as exact surfaces, in world metres.

`surface_distance(model, data, geoms, points [N, 3]) -> [N]`: each point's distance to the
nearest surface of the geoms (analytic for spheres, capsules, cylinders and boxes; exact
point-to-triangle for meshes; other geom types are skipped); `signed=True`: negative inside a
primitive.
`bounding_box(model, data, geoms) -> (lo [3], hi [3])`: the world axis-aligned box of the geoms'
vertices (primitives: the corners of their local bounding boxes); its centre is the object's
reference centre.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

_T = mujoco.mjtGeom


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`[N, M]` distances of points `[N, 3]` to segments `a, b` `[M, 3]`."""
    ab = b - a
    t = np.einsum("nmk,mk->nm", p[:, None] - a[None], ab) / np.maximum((ab * ab).sum(-1), 1e-18)
    closest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.linalg.norm(p[:, None] - closest, axis=-1)


def triangle_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """`[N]` distance of each point `[N, 3]` to the nearest of the triangles `[M, 3, 3]`."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    area = np.linalg.norm(n, axis=-1)
    n = n / np.maximum(area, 1e-18)[:, None]
    out = np.empty(len(p))
    for i in range(0, len(p), 64):
        q = p[i:i + 64]
        h = np.einsum("nmk,mk->nm", q[:, None] - a[None], n)  # signed height over each plane
        proj = q[:, None] - h[..., None] * n[None]
        inside = np.broadcast_to(area[None] > 1e-12, h.shape).copy()
        for u, v in ((a, b), (b, c), (c, a)):
            inside &= np.einsum("nmk,mk->nm", np.cross(v - u, proj - u[None]), n) >= 0
        edges = np.minimum(np.minimum(_segment_distance(q, a, b), _segment_distance(q, b, c)),
                           _segment_distance(q, c, a))
        out[i:i + 64] = np.where(inside, np.abs(h), edges).min(axis=1)
    return out


def _local(points: np.ndarray, data: Any, g: int) -> np.ndarray:
    return (points - data.geom_xpos[g]) @ data.geom_xmat[g].reshape(3, 3)


def _mesh(model: Any, data: Any, g: int) -> tuple[np.ndarray, np.ndarray]:
    m = model.geom_dataid[g]
    v = model.mesh_vert[model.mesh_vertadr[m]:model.mesh_vertadr[m] + model.mesh_vertnum[m]]
    f = model.mesh_face[model.mesh_faceadr[m]:model.mesh_faceadr[m] + model.mesh_facenum[m]]
    world = v.astype(np.float64) @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]
    return world, world[f]


def surface_distance(model: Any, data: Any, geoms: list[int], points: np.ndarray,
                     signed: bool = False) -> np.ndarray:
    """With `signed`, a point inside a primitive (sphere, capsule, cylinder, box) is minus its
    depth; mesh distances stay unsigned."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    best = np.full(len(p), np.inf)
    for g in geoms:
        t, s = model.geom_type[g], model.geom_size[g]
        q = _local(p, data, g)
        if t == _T.mjGEOM_SPHERE:
            d = np.linalg.norm(q, axis=1) - s[0]
        elif t == _T.mjGEOM_CAPSULE:
            axis = np.array([[0.0, 0.0, -s[1]]]), np.array([[0.0, 0.0, s[1]]])
            d = _segment_distance(q, *axis)[:, 0] - s[0]
        elif t == _T.mjGEOM_CYLINDER:
            radial, height = np.linalg.norm(q[:, :2], axis=1) - s[0], np.abs(q[:, 2]) - s[1]
            outside = np.linalg.norm(np.maximum(np.stack([radial, height], 1), 0), axis=1)
            d = np.where((radial < 0) & (height < 0), np.maximum(radial, height), outside)
        elif t == _T.mjGEOM_BOX:
            e = np.abs(q) - s[:3]
            outside = np.linalg.norm(np.maximum(e, 0), axis=1)
            d = np.where((e < 0).all(1), e.max(1), outside)
        elif t == _T.mjGEOM_MESH:
            d = triangle_distance(p, _mesh(model, data, g)[1])
        else:
            continue
        best = np.minimum(best, d if signed or t == _T.mjGEOM_MESH else np.abs(d))
    return best


def bounding_box(model: Any, data: Any, geoms: list[int]) -> tuple[np.ndarray, np.ndarray]:
    pts = []
    for g in geoms:
        t, s = model.geom_type[g], model.geom_size[g]
        if t == _T.mjGEOM_MESH:
            pts.append(_mesh(model, data, g)[0])
            continue
        half = {_T.mjGEOM_SPHERE: (s[0],) * 3, _T.mjGEOM_CAPSULE: (s[0], s[0], s[1] + s[0]),
                _T.mjGEOM_CYLINDER: (s[0], s[0], s[1]), _T.mjGEOM_BOX: tuple(s[:3])}.get(t)
        if half is None:
            continue
        corners = np.array(np.meshgrid(*[(-h, h) for h in half])).reshape(3, -1).T
        pts.append(corners @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
    allp = np.concatenate(pts)
    return allp.min(0), allp.max(0)


def labelled_truth(env: Any, labels: dict[int, str], label: str) -> tuple[np.ndarray, Any]:
    """Ground truth of the object whose geoms `labels` (geom id -> label) name `label`: its
    reference centre (the centre of those geoms' bounding box, metres) and a function
    `points [N, 3] -> [N]` distance to their surface. The suites' `ground_truth`."""
    geoms = [g for g, lab in labels.items() if lab == label]
    if not geoms:
        raise KeyError(f"no object labelled {label!r}")
    lo, hi = bounding_box(env.model, env.data, geoms)
    return 0.5 * (lo + hi), lambda p: surface_distance(env.model, env.data, geoms, p)
