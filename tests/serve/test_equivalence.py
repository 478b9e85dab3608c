"""Episodes through the server (the real openpi-client on loopback) against run_episode.

Actions are compared bit for bit (np.array_equal): the server runs the same controller code on
the same float32 states and keypoints (sent as float64, converted as StateKeypoints converts
them) with the same seed, and CPU torch is deterministic for a fixed thread count, so any
difference is a protocol bug, not rounding.
"""

from __future__ import annotations

import threading

import numpy as np

from tests.serve.conftest import reference
from vls.control import StateKeypoints
from vls.envs.tabletop.env import TabletopEnv
from vls.serve.robot import close, connect, keypoint_field, run_robot_episode

TRACE_KEYS = ("chunk", "stage", "stage_name", "reward", "lambda", "next_stage", "events")


def test_an_episode_through_the_server_is_the_in_process_episode(server):
    _, port = server
    ref = reference("lift-red", "position", 0, 48)
    policy = connect(f"ws://127.0.0.1:{port}")
    got = run_robot_episode(policy, "tabletop", "lift-red", "position", 0, max_steps=48)
    close(policy)
    # both stop at the same step: 48, or earlier where the cube is lifted first (43 since the
    # kept close of 908bdc9); the server must end the episode where run_episode ends it
    assert got["steps"] == ref["steps"] <= 48 and got["success"] == ref["success"]
    assert np.array_equal(got["actions"], ref["actions"])
    assert [{k: s[k] for k in TRACE_KEYS} for s in got["steering"]] == \
        [{k: r[k] for k in TRACE_KEYS} for r in ref["trace"]]
    # the replayed actions make the controller's execution events (on seed 0, a grasp settled
    # in chunk 5; seed 2's grasp falls in chunk 6, past these 48 steps)
    assert any("gripper_closed" in s["events"] for s in got["steering"])
    assert all(s["episode"] == 0 and s["steered"] for s in got["steering"])


def test_concurrent_connections_match_each_run_alone(server):
    _, port = server
    jobs = [("lift-red", "position", 3, None), ("open-drawer", "none", 1, None),
            ("lift-red", "none", 2, "pick up the blue block")]
    results: dict[int, dict] = {}
    errors: list[BaseException] = []
    barrier = threading.Barrier(len(jobs))

    def run(i: int) -> None:
        task, ood, seed, instruction = jobs[i]
        try:
            policy = connect(f"ws://127.0.0.1:{port}")
            barrier.wait(30)
            results[i] = run_robot_episode(policy, "tabletop", task, ood, seed, 24, instruction)
            close(policy)
        except BaseException as e:  # re-raised below, in the test's thread
            errors.append(e)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors, errors
    for i, (task, ood, seed, instruction) in enumerate(jobs):
        ref = reference(task, ood, seed, 24, instruction)
        assert np.array_equal(results[i]["actions"], ref["actions"]), jobs[i]
        assert [s["reward"] for s in results[i]["steering"]] == \
            [r["reward"] for r in ref["trace"]]
    assert results[2]["instruction"] == "pick up the blue block"


def test_reset_and_a_new_prompt_start_new_episodes(server):
    _, port = server
    policy = connect(f"ws://127.0.0.1:{port}")
    first = run_robot_episode(policy, "tabletop", "lift-red", "position", 3, 16)
    again = run_robot_episode(policy, "tabletop", "lift-red", "none", 0, 16)  # reset=True
    assert np.array_equal(first["actions"], reference("lift-red", "position", 3, 24)
                          ["actions"][:16])
    assert np.array_equal(again["actions"], reference("lift-red", "none", 0, 40)["actions"][:16])
    assert [s["episode"] for s in first["steering"] + again["steering"]] == [0, 0, 1, 1]
    assert again["steering"][0]["chunk"] == 0

    # a different prompt, no reset flag: a fresh episode (server default seed 0) at the last row
    env = TabletopEnv("lift-red")
    obs, _ = env.reset(seed=4)
    source = StateKeypoints(env)
    source.table()
    kp = keypoint_field(source)
    r0 = policy.infer({"state": obs[None], "prompt": "pick up the red block", "reset": True,
                       "seed": 7, "keypoints": kp})
    rows = [env.step(a)[0] for a in r0["actions"]]
    kp = keypoint_field(source)
    switched = policy.infer({"state": np.stack(rows), "prompt": "open the drawer",
                             "keypoints": kp})
    other = connect(f"ws://127.0.0.1:{port}")
    fresh = other.infer({"state": rows[-1], "prompt": "open the drawer", "seed": 0,
                         "keypoints": kp})
    close(other)
    close(policy)
    assert switched["steering"]["episode"] == 3 and switched["steering"]["chunk"] == 0
    assert switched["steering"]["instruction"] == "open the drawer"
    assert np.array_equal(switched["actions"], fresh["actions"])
