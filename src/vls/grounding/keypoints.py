"""Keypoint proposal (ReKep's recipe) and tracking, over object point clouds.

Per object, its masked pixels from every view are back-projected to world points `[N, 3]` m, each
carrying its pixel's feature `[C]`. Outliers (points off the object's main density cluster, e.g.
a mask edge bleeding onto the table) are dropped with DBSCAN. Then:
  centre      the centre of the points' axis-aligned box (top and front views together span the
              object's full extent, so this is close to its true centre)
  surface     features reduced by PCA, concatenated with xyz normalised by the object's size,
              k-means with k <= `max_per_object`; each cluster's member nearest its centre (so the
              keypoint is an observed surface point); candidates outside the workspace dropped;
              candidates closer than `merge_radius` merged (MeanShift).
Ids are stable: objects in the order asked, the centre first, surface points ordered by xyz.
Tracking moves a keypoint with its object's centre and snaps it to the object's nearest
observed point; an object that is not seen keeps its last keypoints (`stale`), and one whose
points still lie on its last cloud (`still`: partly hidden, not moved) keeps them too.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from vls.grounding.camera import GroundingError


@dataclass(frozen=True)
class ProposalConfig:
    max_per_object: int = 4  # surface keypoints per object (the k-means bound); plus the centre
    pca_dims: int = 3
    xyz_weight: float = 1.0  # weight of normalised xyz against the (unit-variance) features
    merge_radius: float = 0.02  # m
    outlier_radius: float = 0.015  # m: DBSCAN eps for the outlier filter, at least
    # outlier_spacing x the cloud's median point spacing: a far object seen at a grazing angle
    # (LIBERO's cream cheese 1.1 m from the agentview camera: 8 mm between its points, its top's
    # rows 1.3 cm apart) kept only its front rows at 1.5 cm, its centre 1.7-2.7 cm towards the
    # camera, and the hand closed in front of it
    outlier_spacing: float = 2.5
    min_points: int = 8  # an object with fewer points after filtering gets no keypoints
    max_points: int = 3000  # per object, subsampled (deterministically) above this
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.max_per_object < 0 or self.pca_dims < 1 or self.min_points < 1:
            raise GroundingError("max_per_object >= 0, pca_dims >= 1, min_points >= 1")
        if not (self.merge_radius > 0 and self.outlier_radius > 0 and self.xyz_weight >= 0):
            raise GroundingError("merge_radius and outlier_radius must be > 0 metres")
        if self.outlier_spacing < 0:
            raise GroundingError("outlier_spacing must be >= 0")


@dataclass
class ObjectCloud:
    label: str
    points: np.ndarray  # [N, 3] world metres
    features: np.ndarray  # [N, C]
    views: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class GroundedKeypoint:
    id: int
    label: str  # the centre: the object's label; surface points: "<label> point <j>"
    object: str
    kind: str  # "centre" | "surface"
    xyz: tuple[float, float, float]  # world metres
    stale: bool = False  # not seen in the latest frames: the last known position


def _sklearn():
    try:
        import sklearn.cluster as cluster
        import sklearn.decomposition as decomposition
    except ImportError as e:
        raise GroundingError("keypoint clustering needs scikit-learn: pip install "
                             "'vls[grounding]'") from e
    return cluster, decomposition


def clean(cloud: ObjectCloud, config: ProposalConfig) -> ObjectCloud:
    """Subsample to `max_points`, keep the largest DBSCAN cluster (its radius scaled up for a
    sparse cloud: `ProposalConfig.outlier_spacing`)."""
    cluster, _ = _sklearn()
    pts, feats = cloud.points, cloud.features
    if len(pts) > config.max_points:
        keep = np.random.default_rng(config.seed).choice(len(pts), config.max_points,
                                                         replace=False)
        keep.sort()
        pts, feats = pts[keep], feats[keep]
    if len(pts) >= config.min_points:
        from scipy.spatial import cKDTree

        spacing = float(np.median(cKDTree(pts).query(pts, k=2)[0][:, 1]))
        eps = max(config.outlier_radius, config.outlier_spacing * spacing)
        labels = cluster.DBSCAN(eps=eps, min_samples=4).fit_predict(pts)
        if (labels >= 0).any():
            main = np.bincount(labels[labels >= 0]).argmax()
            pts, feats = pts[labels == main], feats[labels == main]
    return ObjectCloud(cloud.label, pts, feats, cloud.views)


def centre(points: np.ndarray) -> np.ndarray:
    return 0.5 * (points.min(axis=0) + points.max(axis=0))


def _inside(xyz: np.ndarray, workspace) -> bool:
    if workspace is None:
        return True
    lo, hi = (np.asarray(b) for b in workspace)
    return bool(np.all(xyz >= lo) and np.all(xyz <= hi))


def surface_points(cloud: ObjectCloud, config: ProposalConfig) -> np.ndarray:
    """`[k, 3]` surface candidates of one (clean) object cloud, ordered by xyz."""
    cluster, decomposition = _sklearn()
    pts, feats = cloud.points, cloud.features.astype(np.float64)
    k = min(config.max_per_object, len(pts) // config.min_points)
    if k < 1:
        return np.zeros((0, 3))
    f = (feats - feats.mean(0)) / (feats.std(0) + 1e-6)
    dims = min(config.pca_dims, f.shape[1], len(pts) - 1)
    if dims >= 1 and f.shape[1] > dims:
        f = decomposition.PCA(dims, random_state=config.seed).fit_transform(f)
        f = f / (f.std(0) + 1e-6)
    size = max(float(np.ptp(pts, axis=0).max()), 1e-3)
    x = np.concatenate([f, config.xyz_weight * (pts - pts.mean(0)) / size], axis=1)
    km = cluster.KMeans(k, n_init=3, random_state=config.seed).fit(x)
    cands = []
    for c in range(k):
        members = np.flatnonzero(km.labels_ == c)
        if len(members):
            near = members[np.argmin(((x[members] - km.cluster_centers_[c]) ** 2).sum(1))]
            if _inside(pts[near], config.workspace):
                cands.append(pts[near])
    if not cands:
        return np.zeros((0, 3))
    cands = np.stack(cands)
    if len(cands) > 1:  # merge near candidates; keep the member nearest each group's mean
        groups = cluster.MeanShift(bandwidth=config.merge_radius).fit_predict(cands)
        cands = np.stack([cands[groups == g][np.argmin(np.linalg.norm(
            cands[groups == g] - cands[groups == g].mean(0), axis=1))] for g in np.unique(groups)])
    return cands[np.lexsort(np.round(cands, 4).T[::-1])]


def propose(clouds: list[ObjectCloud], config: ProposalConfig) -> list[GroundedKeypoint]:
    """Keypoints of every object with enough points, ids 0..K-1 (see the module docstring)."""
    out: list[GroundedKeypoint] = []
    for raw in clouds:
        cloud = clean(raw, config)
        if len(cloud.points) < config.min_points:
            continue
        c = centre(cloud.points)
        if not _inside(c, config.workspace):
            continue
        out.append(GroundedKeypoint(len(out), cloud.label, cloud.label, "centre", tuple(c)))
        for j, p in enumerate(surface_points(cloud, config), start=1):
            out.append(GroundedKeypoint(len(out), f"{cloud.label} point {j}", cloud.label,
                                        "surface", tuple(float(v) for v in p)))
    return out


STILL_M = 0.004  # m: median distance to its last cloud below which an object is still


def still(points: np.ndarray, last: np.ndarray) -> bool:
    """Whether the object seen now as `points` [N, 3] (m) lies where it lay when seen as `last`
    [M, 3]: the median distance of its points to the old cloud is below STILL_M. A part of the
    object hidden now (the arm, a carried object in front of it) does not count against it."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(last).query(points, k=1)
    return bool(np.median(d) < STILL_M)


def track(keypoints: list[GroundedKeypoint], clouds: list[ObjectCloud],
          config: ProposalConfig, last: dict[str, np.ndarray] | None = None
          ) -> list[GroundedKeypoint]:
    """The same keypoints (ids, labels) at their positions in the new clouds. `last` (label ->
    points [N, 3] m, kept by the caller from call to call, updated here): each object's cloud
    where its keypoints were last placed. An object whose points still lie on it (`still`)
    keeps its keypoints: the box centre of a partly hidden object moves by centimetres when
    nothing moved (a plate under the carried bowl: 2.7 cm, LIBERO dev seed 1021)."""
    now = {}
    for raw in clouds:
        cloud = clean(raw, config)
        if len(cloud.points) >= config.min_points:
            now[cloud.label] = cloud.points
    unmoved = set()
    if last is not None:
        for label, pts in now.items():
            if label in last and still(pts, last[label]):
                unmoved.add(label)
            else:
                last[label] = pts
    old_centre = {k.object: np.array(k.xyz) for k in keypoints if k.kind == "centre"}
    out = []
    for k in keypoints:
        pts = now.get(k.object)
        if pts is None:
            out.append(replace(k, stale=True))
            continue
        if k.object in unmoved:
            out.append(replace(k, stale=False))
            continue
        c = centre(pts)
        if k.kind == "centre":
            xyz = c
        else:
            moved = np.array(k.xyz) + (c - old_centre.get(k.object, c))
            xyz = pts[np.argmin(np.linalg.norm(pts - moved, axis=1))]
        out.append(replace(k, xyz=tuple(float(v) for v in xyz), stale=False))
    return out
