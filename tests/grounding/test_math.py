"""Camera model, frame validation, proposal and tracking on synthetic clouds (no simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from vls.grounding.camera import GroundingError, RGBDFrame, backproject, intrinsics, project
from vls.grounding.keypoints import ObjectCloud, ProposalConfig, clean, propose, track

K = intrinsics(60.0, 64, 48)
POSE = np.eye(4)
POSE[:3, 3] = (0.1, -0.2, 0.5)


def frame(depth=None, **kw):
    depth = np.full((48, 64), 1.0, np.float32) if depth is None else depth
    rgb = kw.pop("rgb", np.zeros(depth.shape + (3,), np.uint8))
    return RGBDFrame(rgb, depth, kw.pop("k", K), kw.pop("pose", POSE), **kw)


def test_backprojection_golden_and_round_trip():
    depth = np.zeros((48, 64), np.float32)
    depth[23, 31] = 2.0  # pixel (u 31, v 23): its centre (31.5, 23.5) is the principal point
    k = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    pts = backproject(depth, k, POSE)
    np.testing.assert_allclose(pts, [[0.1, -0.2, 2.5]])  # straight ahead, 2 m
    rng = np.random.default_rng(0)
    full = rng.uniform(0.5, 3.0, (48, 64)).astype(np.float32)
    world = backproject(full, K, POSE)
    uv = project(world, K, POSE)
    v, u = np.nonzero(full > 0)
    np.testing.assert_allclose(uv, np.stack([u, v], 1), atol=1e-6)


@pytest.mark.parametrize("bad, match", [
    (dict(depth=np.full((48, 60), 1.0, np.float32), rgb=np.zeros((48, 64, 3), np.uint8)),
     "differ in size"),
    (dict(depth=np.full((48, 64), np.nan, np.float32)), "no valid pixel"),
    (dict(depth=np.zeros((48, 64), np.float32)), "no valid pixel"),
    (dict(depth=np.full((48, 64), -1.0, np.float32)), ">= 0"),
    (dict(depth=np.full((48, 64), 1, np.int32)), "float"),
    (dict(rgb=np.zeros((48, 64, 3), np.float32)), "uint8"),
    (dict(k=np.zeros((3, 3))), "pinhole"),
    (dict(pose=np.full((4, 4), np.nan)), "cam_to_world"),
    (dict(segmentation=np.zeros((10, 10), np.int32)), "segmentation"),
])
def test_bad_frames_are_refused_clearly(bad, match):
    depth = bad.pop("depth", None)
    if "rgb" in bad and depth is None:
        depth = np.full((48, 64), 1.0, np.float32)
    with pytest.raises(GroundingError, match=match):
        frame(depth, **bad)


def test_nan_depth_pixels_are_missing_not_points():
    depth = np.full((48, 64), 1.0, np.float32)
    depth[:10] = np.nan
    f = frame(depth)
    assert len(f.points()) == 38 * 64 and np.isfinite(f.points()).all()
    with pytest.raises(GroundingError, match="mask"):
        f.points(np.ones((5, 5), bool))


def box_cloud(centre, half=(0.02, 0.02, 0.02), n=600, seed=0):
    """Points on the surface of an axis-aligned box, features = which face."""
    rng = np.random.default_rng(seed)
    face = rng.integers(0, 6, n)
    p = rng.uniform(-1, 1, (n, 3))
    p[np.arange(n), face // 2] = np.where(face % 2, 1.0, -1.0)
    feats = np.eye(6)[face] + 0.01 * rng.standard_normal((n, 6))
    return p * np.array(half) + np.array(centre), feats


def test_proposal_centre_count_membership_and_stable_ids():
    pts, feats = box_cloud((0.1, 0.6, 0.02))
    cfg = ProposalConfig(max_per_object=4)
    kps = propose([ObjectCloud("red cube", pts, feats)], cfg)
    assert kps[0].kind == "centre" and kps[0].label == "red cube"
    np.testing.assert_allclose(kps[0].xyz, (0.1, 0.6, 0.02), atol=2e-3)
    surface = [k for k in kps if k.kind == "surface"]
    assert 1 <= len(surface) <= 4 and [k.id for k in kps] == list(range(len(kps)))
    for k in surface:  # observed points, not cluster means in the air
        assert np.linalg.norm(pts - np.array(k.xyz), axis=1).min() < 1e-12
        assert k.label.startswith("red cube point ")
    again = propose([ObjectCloud("red cube", pts, feats)], cfg)
    assert again == kps


def test_outliers_are_dropped_before_the_centre():
    pts, feats = box_cloud((0.0, 0.5, 0.02))
    stray = np.array([[0.3, 0.5, 0.0]] * 3)  # a mask edge that bled onto the table
    cloud = ObjectCloud("cube", np.concatenate([pts, stray]), np.concatenate([feats, feats[:3]]))
    assert len(clean(cloud, ProposalConfig()).points) == len(pts)
    kps = propose([cloud], ProposalConfig())
    np.testing.assert_allclose(kps[0].xyz, (0.0, 0.5, 0.02), atol=2e-3)


def _seen_box(centre, half, eye, size=128, fovy=45.0):
    """The points a pinhole camera at `eye` looking at `centre` sees of an axis-aligned box
    (ray-box intersection per pixel centre), as a simulator's depth and mask give them."""
    centre, half, eye = (np.asarray(v, float) for v in (centre, half, eye))
    fwd = (centre - eye) / np.linalg.norm(centre - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    k = intrinsics(fovy, size, size)
    u, v = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    rays = ((u - k[0, 2]) / k[0, 0])[..., None] * right \
        + ((v - k[1, 2]) / k[1, 1])[..., None] * down + fwd
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (centre - half - eye) / rays
        t1 = (centre + half - eye) / rays
    near = np.nanmax(np.minimum(t0, t1), axis=-1)
    far = np.nanmin(np.maximum(t0, t1), axis=-1)
    hit = (near <= far) & (near > 0)
    return eye + near[hit][:, None] * rays[hit]


def test_a_far_flat_box_seen_at_a_grazing_angle_keeps_its_far_rows():
    # LIBERO's cream cheese (8.1 x 4.3 x 1.8 cm) 1.1 m from the agentview camera, 33 degrees
    # under it, at 128 x 128: its points 8 mm apart, its top's rows 1.3 cm apart
    centre, half = (-0.42, 0.2, 0.909), (0.0405, 0.0215, 0.009)
    pts = _seen_box(centre, half, eye=(0.66, 0.0, 1.61))
    assert 25 <= len(pts) <= 60
    cloud = ObjectCloud("cream cheese", pts, np.zeros((len(pts), 0)))
    kept = clean(cloud, ProposalConfig())
    assert len(kept.points) == len(pts)  # a fixed 1.5 cm radius kept 27 of 37 on LIBERO
    np.testing.assert_allclose(propose([cloud], ProposalConfig(max_per_object=0))[0].xyz,
                               centre, atol=0.01)
    # with the radius fixed at 1.5 cm the far rows go, and the centre comes towards the camera
    fixed = propose([cloud], ProposalConfig(max_per_object=0, outlier_spacing=0.0))[0].xyz
    assert fixed[0] - centre[0] > 0.015
    # a stray 10 cm behind it (a mask that bled onto the table) still goes
    stray = np.array([[centre[0] - 0.1, centre[1], 0.9]] * 3)
    dirty = ObjectCloud("cream cheese", np.concatenate([pts, stray]), np.zeros((len(pts) + 3, 0)))
    assert len(clean(dirty, ProposalConfig()).points) == len(pts)


def test_near_candidates_merge_and_workspace_filters():
    pts, feats = box_cloud((0.0, 0.5, 0.02), half=(0.004, 0.004, 0.004))  # 8 mm: one keypoint
    kps = propose([ObjectCloud("bead", pts, feats)], ProposalConfig(max_per_object=6))
    assert sum(k.kind == "surface" for k in kps) == 1
    far = propose([ObjectCloud("bead", pts, feats)], ProposalConfig(
        workspace=((0.5, 0.5, 0.0), (1.0, 1.0, 1.0))))
    assert far == []


def test_bounded_count_on_a_big_dense_cloud():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.5, 0.5, (20000, 3))  # real depth: many points, no structure
    kps = propose([ObjectCloud("table", pts, rng.standard_normal((20000, 16)))],
                  ProposalConfig(max_per_object=5))
    assert len(kps) <= 6


def test_tracking_follows_a_moved_object_and_marks_unseen_ones_stale():
    pts, feats = box_cloud((0.0, 0.5, 0.02))
    cfg = ProposalConfig()
    kps = propose([ObjectCloud("cube", pts, feats)], cfg)
    shift = np.array([0.05, -0.03, 0.1])
    moved = track(kps, [ObjectCloud("cube", pts + shift, np.zeros((len(pts), 0)))], cfg)
    for a, b in zip(kps, moved, strict=True):
        assert (a.id, a.label) == (b.id, b.label) and not b.stale
        np.testing.assert_allclose(np.array(b.xyz) - a.xyz, shift, atol=3e-3)
    unseen = track(kps, [], cfg)
    assert all(k.stale for k in unseen) and [k.xyz for k in unseen] == [k.xyz for k in kps]


def test_a_partly_hidden_object_that_did_not_move_keeps_its_keypoint():
    pts, feats = box_cloud((0.0, 0.5, 0.02), half=(0.07, 0.07, 0.01))  # a plate
    cfg = ProposalConfig(max_per_object=0)
    kps = propose([ObjectCloud("plate", pts, feats)], cfg)
    half = pts[pts[:, 0] > 0.0]  # its left half hidden behind a carried bowl
    cloud = lambda p: [ObjectCloud("plate", p, np.zeros((len(p), 0)))]  # noqa: E731
    memory: dict = {}
    assert track(kps, cloud(pts), cfg, memory)[0].xyz == kps[0].xyz  # fully seen: no change
    hidden = track(kps, cloud(half), cfg)[0].xyz  # no memory: the visible box's centre
    assert hidden[0] - kps[0].xyz[0] > 0.03
    assert track(kps, cloud(half), cfg, memory)[0].xyz == kps[0].xyz  # on its last cloud
    shift = np.array([0.03, 0.0, 0.0])  # it moves: the keypoint follows, memory renewed
    moved = track(kps, cloud(pts + shift), cfg, memory)[0]
    np.testing.assert_allclose(np.array(moved.xyz) - kps[0].xyz, shift, atol=3e-3)
    np.testing.assert_allclose(memory["plate"].mean(axis=0), (pts + shift).mean(axis=0), atol=1e-3)
