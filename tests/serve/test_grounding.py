"""Keypoints grounded on the server from the RGB-D views a robot sends: the same episode as
`run_episode(keypoints="grounding")` in-process, and bad views refused clearly."""

from __future__ import annotations

import numpy as np
import pytest

from tests.serve.conftest import lift_red_views, reference
from vls.serve import ProtocolError, Session, parse
from vls.serve.robot import close, connect, run_robot_episode


def test_grounded_episode_through_the_server_equals_in_process(server):
    _, port = server
    ref = reference("push-red-left", "position", 4, 24, keypoints="grounding")
    policy = connect(f"ws://127.0.0.1:{port}")
    try:
        rec = run_robot_episode(policy, "tabletop", "push-red-left", "position", 4,
                                max_steps=24, keypoints="grounding")
    finally:
        close(policy)
    assert rec["steps"] == ref["steps"] and rec["program_error"] is None
    np.testing.assert_array_equal(rec["actions"], ref["actions"])
    assert [s["reward"] for s in rec["steering"]] == [r["reward"] for r in ref["trace"]]


def test_bad_grounding_views_are_protocol_errors(engine):
    obs, info, payload = lift_red_views()
    base = {"state": obs, "prompt": info["instruction"]}
    out = Session(engine).infer(parse({**base, "grounding": payload}, 41))
    assert out["steering"]["steered"] and out["steering"]["program_error"] is None
    with pytest.raises(ProtocolError, match="neither 'keypoints'"):
        Session(engine).infer(parse(base, 41))
    view = dict(payload["views"][0])
    view["depth"] = view["depth"][:10]
    with pytest.raises(ProtocolError, match="differ in size"):
        Session(engine).infer(parse({**base, "grounding": {**payload, "views": [view]}}, 41))
    view = dict(payload["views"][0], segmentation=np.zeros((224, 224), np.float32))
    with pytest.raises(ProtocolError, match="segmentation must be an int"):
        Session(engine).infer(parse({**base, "grounding": {**payload, "views": [view]}}, 41))
    with pytest.raises(ProtocolError, match="grounding failed"):
        Session(engine).infer(parse({**base, "grounding": {**payload, "objects": ["unicorn"]}},
                                    41))
