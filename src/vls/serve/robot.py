"""`vls robot`: a simulated robot as a client of `vls serve`, through the real openpi-client.

Per episode: reset the env, send the first observation (state, prompt, reset=True, seed, the
simulator's keypoint table), execute every row of each response, and send the states observed
after each executed action (protocol.py) with the keypoints now, until success, truncation or
max_steps — the loop run_episode runs in-process, so the same seed gives the same episode.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vls.control import StateKeypoints
from vls.envs.suites import get_suite
from vls.training.runner import completion_checker


def keypoint_field(source: StateKeypoints) -> dict[str, Any]:
    """The observation's "keypoints": the simulator's table now, in the table's order."""
    now = dict(source.env.scene_points())  # label -> xyz metres (float64)
    return {"labels": list(source.labels),
            "xyz": np.stack([np.asarray(now[label], dtype=np.float64)
                             for label in source.labels])}


def grounding_payload(env: Any, cams: Any) -> dict[str, Any]:
    """The observation's "grounding": the grounding cameras' calibrated RGB-D views now, with
    segmentation ids, their object labels and the objects present (the table's order)."""
    from vls.envs.tabletop import grounding as tg

    views = [{"name": f.name, "rgb": f.rgb, "depth": f.depth, "intrinsics": f.intrinsics,
              "cam_to_world": f.cam_to_world, "segmentation": f.segmentation}
             for f in tg.frames(env, cams)]
    return {"views": views, "labels": {str(k): v for k, v in tg.object_labels(env).items()},
            "objects": tg.present(env)}


def connect(server: str) -> Any:
    """The openpi-client policy for `ws://HOST:PORT` (raises if nothing answers there)."""
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    return WebsocketClientPolicy(host=server)


def close(policy: Any) -> None:
    """Close the client's connection (openpi-client 0.1.2 has no close(); its socket is `_ws`)."""
    ws = getattr(policy, "_ws", None)
    if ws is not None:
        ws.close()


def run_robot_episode(policy: Any, suite_name: str, task: str, ood: str, seed: int,
                      max_steps: int | None = None, instruction: str | None = None,
                      keypoints: str = "state") -> dict[str, Any]:
    """One episode through the server: {"task", "ood", "seed", "instruction", "success",
    "steps", "completed", "infer_ms" (server_timing per chunk), "stage_reached",
    "program_error", "steering" (per-chunk steering states), "actions" [steps, A]}.
    `keypoints`: "state" sends the simulator's keypoint table; "grounding" sends the RGB-D views
    (tabletop) and the server grounds them, as `vls eval --keypoints grounding` does in-process."""
    suite = get_suite(suite_name)
    if task not in suite.tasks:
        raise ValueError(f"unknown {suite_name} task {task!r}; known: {sorted(suite.tasks)}")
    meta = policy.get_server_metadata()
    env = suite.make_env(task, ood)
    obs, info = env.reset(seed=seed)
    if meta.get("obs_dim") not in (None, len(obs)):
        raise ValueError(f"the server's policy takes {meta['obs_dim']} state values, the "
                         f"{suite_name} env gives {len(obs)}")
    instruction = instruction or info["instruction"]
    if keypoints not in ("state", "grounding"):
        raise ValueError(f"keypoints {keypoints!r}: use state or grounding")
    if keypoints == "grounding" and suite_name != "tabletop":
        raise ValueError("grounding views are sent from the tabletop suite")
    cams = None
    if keypoints == "grounding":
        from vls.envs.tabletop.env import GROUNDING_CAMERAS

        cams = env.cameras(GROUNDING_CAMERAS)
        where = lambda: {"grounding": grounding_payload(env, cams)}  # noqa: E731
    else:
        source = StateKeypoints(env)
        source.table()
        where = lambda: {"keypoints": keypoint_field(source)}  # noqa: E731
    check = completion_checker(env)
    msg: dict[str, Any] = {"state": obs[None], "prompt": instruction, "reset": True,
                           "seed": seed, **where()}
    limit = max_steps or env.max_steps
    steps, success, completed, done = 0, False, set(), False
    infer_ms, states_log, actions = [], [], []
    try:
        while not done:
            resp = policy.infer(msg)
            infer_ms.append(float(resp["server_timing"]["infer_ms"]))
            states_log.append(resp.get("steering", {}))
            observed = []
            for a in np.asarray(resp["actions"]):
                steps += 1
                actions.append(a)
                obs, _, success, truncated, _ = env.step(a)
                completed = check(success)
                observed.append(obs)
                if success or truncated or steps >= limit:
                    done = True
                    break
            msg = {"state": np.stack(observed), "prompt": instruction, **where()}
    finally:
        if cams is not None:
            cams.close()
        env.close()
    reached = [s.get("next_stage", 0) for s in states_log if s.get("steered")]
    return {"task": task, "ood": ood, "seed": seed, "instruction": instruction,
            "success": bool(success), "steps": steps, "completed": sorted(completed),
            "infer_ms": [round(v, 2) for v in infer_ms],
            "stage_reached": max(reached, default=0),
            "program_error": states_log[0].get("program_error") if states_log else None,
            "steering": states_log, "actions": np.stack(actions)}
