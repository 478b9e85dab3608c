"""Grounding on rendered tabletop frames against the simulator's ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from vls.control.keypoints import GroundedKeypoints, StateKeypoints
from vls.envs.geometry import triangle_distance
from vls.envs.tabletop import grounding as tg
from vls.envs.tabletop.env import GROUNDING_CAMERAS, TabletopEnv
from vls.evaluation.grounding import ground_scene, make_grounder
from vls.grounding.annotate import annotate
from vls.grounding.camera import GroundingError
from vls.grounding.segmentation import Mask, SimulatorSegmenter


@pytest.fixture(scope="module")
def scenes():
    return [ground_scene(seed, ood) for ood in ("position", "distractor") for seed in (0, 1)]


def test_every_object_grounded_within_the_bounds(scenes):
    centre = []
    for report in scenes:
        assert report["missing"] == []
        for label, row in report["objects"].items():
            assert 1 <= row["keypoints"] <= 5, label  # centre + at most 4 surface points
            assert row["max_surface_error_m"] <= 0.01, label
            centre.append(row["center_error_m"])
        assert report["views"] == len(GROUNDING_CAMERAS)
    assert np.median(centre) <= 0.015
    labels = set(scenes[-1]["objects"])
    assert {"red cube", "drawer handle", "button", "lever", "yellow sphere"} <= labels


def test_exact_surface_distance_golden():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    pts = np.array([[0.2, 0.2, 0.5], [2.0, 0.0, 0.0], [-1.0, -1.0, 0.0]])
    np.testing.assert_allclose(triangle_distance(pts, tri), [0.5, 1.0, np.sqrt(2)])
    env = TabletopEnv("lift-red")
    env.reset(seed=0)
    centre, distance = tg.ground_truth(env, "red cube")
    np.testing.assert_allclose(centre, env.data.body("red_cube").xpos, atol=1e-6)
    np.testing.assert_allclose(distance(np.array([centre, centre + [0, 0, 0.05]])),
                               [0.02, 0.03], atol=1e-6)  # 4 cm cube: inside 2 cm, above 3 cm


def test_grounded_source_matches_state_and_follows_a_moved_cube():
    env = TabletopEnv("lift-red", "position")
    env.reset(seed=2)
    cams = env.cameras(GROUNDING_CAMERAS)
    try:
        source = GroundedKeypoints(make_grounder(env), lambda: tg.frames(env, cams),
                                   tg.present(env))
        table = {k.label: np.array(k.xyz) for k in source.table()}
        state = {k.label: np.array(k.xyz) for k in StateKeypoints(env).table()}
        for label in ("red cube", "blue cube", "pink cube", "drawer handle", "button"):
            assert np.linalg.norm(table[label] - state[label]) < 0.02, label
        ids = [k.label for k in source.keypoints]
        red = ids.index("red cube")
        adr = env.model.jnt_qposadr[env.model.joint("red_cube_free").id]
        env.data.qpos[adr:adr + 2] += (0.08, -0.05)
        import mujoco

        mujoco.mj_forward(env.model, env.data)
        now = source.positions()
        assert now.shape == (len(ids), 3) and now.dtype == torch.float32
        np.testing.assert_allclose(now[red].numpy(), env.data.body("red_cube").xpos, atol=0.01)
        assert np.linalg.norm(now[red].numpy() - table["red cube"]) > 0.08
    finally:
        cams.close()


def front_view(seed: int = 0):
    """`(env, its front camera's frame)` of a lift-red layout."""
    env = TabletopEnv("lift-red")
    env.reset(seed=seed)
    cams = env.cameras(("front",))
    try:
        return env, tg.frames(env, cams)[0]
    finally:
        cams.close()


def test_annotated_image_marks_the_keypoints():
    env, frame = front_view()
    result = make_grounder(env).ground([frame], ["red cube"])
    img = annotate(frame, result.keypoints, scale=2)
    assert img.shape == (2 * frame.shape[0], 2 * frame.shape[1], 3)
    u, v = (frame.project(np.array([result.keypoints[0].xyz]))[0] + 0.5) * 2
    plain = annotate(frame, [], scale=2)
    assert np.abs(img[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4].astype(int)
                  - plain[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4]).sum() > 0


def test_bad_masks_and_missing_segmentation_are_clear_errors():
    env, frame = front_view()
    grounder = make_grounder(env)
    with pytest.raises(GroundingError, match="no object"):
        grounder.ground([frame], ["no such thing"])  # every mask empty
    with pytest.raises(GroundingError, match="at least one"):
        grounder.ground([])
    frame.segmentation = None
    with pytest.raises(GroundingError, match="segmentation"):
        SimulatorSegmenter({0: "x"}).segment(frame)

    class Wrong:
        name = "wrong"

        def segment(self, f, labels=None):
            return [Mask("cube", np.ones((10, 10), bool))]

    grounder.segmenter = Wrong()
    with pytest.raises(GroundingError, match="differ in size"):
        grounder.ground([frame])


def test_ground_cli_writes_keypoints_and_images(tmp_path, capsys):
    from vls.cli import main

    assert main(["ground", "--suite", "tabletop", "--seed", "1", "--ood", "distractor",
                 "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"objects", "median_center_error_m", "ms_per_frame"}
    assert out["objects"]["red cube"]["keypoints"] >= 1
    saved = json.loads((tmp_path / "keypoints.json").read_text())
    from vls.rewards.program import parse_keypoints

    assert len(parse_keypoints(saved["keypoints"])) == len(saved["detail"])
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        f"annotated_{v}.png" for v in sorted(GROUNDING_CAMERAS)]
    assert main(["ground", "--suite", "calvin", "--out", str(tmp_path)]) == 2
    assert main(["ground", "--segmenter", "magic", "--out", str(tmp_path)]) == 1
