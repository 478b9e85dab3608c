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


def test_eval_cli_takes_keypoints_and_refuses_grounding_off_the_tabletop(tmp_path, capsys):
    import json

    from vls.cli import main

    assert main(["eval", "--suite", "tabletop", "--tasks", "press-button", "--ood", "position",
                 "--methods", "vls", "--episodes", "1", "--max-steps", "8", "--keypoints",
                 "grounding", "--out", str(tmp_path), "--json"]) == 0
    line = json.loads((tmp_path / "episodes.jsonl").read_text().splitlines()[0])
    assert line["keypoints"] == "grounding" and line["grounding_ms"]
    capsys.readouterr()
    assert main(["eval", "--suite", "metaworld", "--tasks", "reach", "--methods", "vls",
                 "--keypoints", "grounding", "--out", str(tmp_path / "mw")]) != 0
    assert "tabletop" in capsys.readouterr().err
