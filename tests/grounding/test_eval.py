"""Grounded keypoints end to end: the controller steers with keypoints grounded from RGB-D."""

from __future__ import annotations

import numpy as np

from vls.evaluation.episode import EpisodeSpec, run_episode


def spec(keypoints: str, **kw) -> EpisodeSpec:
    return EpisodeSpec("tabletop", "lift-red", "position", 3, "vls", "tabletop-play-diffusion",
                       max_steps=24, keypoints=keypoints, **kw)


def test_episode_with_grounded_keypoints():
    rec = run_episode(spec("grounding"), trace=True)
    assert rec["keypoints"] == "grounding" and rec["program_error"] is None and rec["stages"] >= 2
    chunks = len(rec["trace"])
    assert chunks >= 3 and len(rec["grounding_ms"]) == chunks + 1  # the table, then every chunk
    state = run_episode(spec("state"), trace=True)
    assert "keypoints" not in state and "grounding_ms" not in state
    # the same scene, the rewards computed on other (grounded) keypoint positions
    assert not np.allclose([r["reward"] for r in rec["trace"]],
                           [r["reward"] for r in state["trace"]], atol=0, rtol=0)


def test_eval_cli_grounds_keypoints_on_the_tabletop_and_meta_world(tmp_path, capsys):
    import json

    from vls.cli import main

    assert main(["eval", "--suite", "tabletop", "--tasks", "press-button", "--ood", "position",
                 "--methods", "vls", "--episodes", "1", "--max-steps", "8", "--keypoints",
                 "grounding", "--out", str(tmp_path), "--json"]) == 0
    line = json.loads((tmp_path / "episodes.jsonl").read_text().splitlines()[0])
    assert line["keypoints"] == "grounding" and line["grounding_ms"]
    capsys.readouterr()
    # Meta-World grounds too (the default): the puck from its views, the goal it observes
    assert main(["eval", "--suite", "metaworld", "--tasks", "reach", "--methods", "vls",
                 "--episodes", "1", "--max-steps", "8", "--out", str(tmp_path / "mw"),
                 "--json"]) == 0
    line = json.loads((tmp_path / "mw" / "episodes.jsonl").read_text().splitlines()[0])
    assert line["keypoint_source"] == "grounding" and line["program_error"] is None
    capsys.readouterr()


def test_meta_world_grounding_labels_each_task_s_object_and_lists_the_observed_goal():
    """Every Meta-World task grounds the object its program reads, within a few centimetres of
    the point its observation carries; the goal (an invisible site, in the policy's input) is
    an anchor, exactly the observed point."""
    import numpy as np

    from vls.control import StateKeypoints
    from vls.envs.metaworld import TASKS, MetaWorldEnv
    from vls.evaluation.grounding import keypoint_source

    for name in ("drawer-open", "button-press", "push"):
        env = MetaWorldEnv(name, ood="position")
        try:
            env.reset(seed=1000)
            source, cams = keypoint_source(env, "metaworld", "grounding")
            grounded = {k.label: np.array(k.xyz) for k in source.table()}
            cams.close()
            state = {k.label: np.array(k.xyz) for k in StateKeypoints(env).table()}
        finally:
            env.close()
        assert set(state) <= set(grounded), name
        for label, xyz in state.items():
            err = np.linalg.norm(grounded[label] - xyz)
            assert err < (1e-9 if label == "goal" else 0.05), (name, label, err)
        assert ("goal" in grounded) == TASKS[name].has_goal
