"""How often the finger-signal grasp detector agrees with a privileged oracle (issue 20).

Usage: .venv/bin/python benchmarks/gripper_events.py DEMO_DIR [DEMO_DIR ...] [--suite S] [--json]

Replays recorded LIBERO (or, with `--suite metaworld`, Meta-World) demonstrations (`vls collect`
HDF5: per step the state before the action, and the action) through the controller's own event
logic (`VLSController._execution_events`, fed 8 executed actions at a time as in an episode, the
objects' positions as its keypoints) with the suite's settings, and judges each close it reports
or rejects against what the simulator state says afterwards:

- the detector (what a robot has): a close held `grasp_settle` steps with the Panda's fingers
  stopped more than `hold_gap` apart is a grasp (`ControllerConfig.finger_gap`);
- the oracle (privileged): the close took hold of something: while the gripper stays closed,
  within `WINDOW` steps after the close was judged, some movable object moves at least 2 cm
  (`MOVE_M`) or some fixture joint (drawer, door, knob) at least 2 cm or 0.1 rad (`JOINT`).

The distance rule it replaced (a close within 4 cm of a keypoint) is judged the same way.
A close counts once, when judged. Reported: the confusion matrix and the agreement, per folder.
Object positions are read from the state vector's layout (`LiberoEnv.state_fields`: 16
proprioceptive numbers, then position (3) and quaternion (4) per movable object, then one number
per fixture joint), so no simulator is needed. Meta-World's 39 numbers: the hand (3, 4.5 cm
over the fingertips), the fingers' opening (1), then two objects' position (3) and quaternion
(4) (a drawer's or a door's handle moves with its joint), the previous frame's 18, the goal (3).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from vls.envs.demos import load_demos

PROPRIO = 16  # eef pos 3, quat 4, fingers 2, joints 7
MOVE_M = 0.02
JOINT = 0.02  # a drawer's metres or a knob's / door's radians (0.02 rad = 1.1 degrees)
WINDOW = 40


MW_STATE = 39  # Meta-World's state vector (above)


def object_positions(states: np.ndarray) -> np.ndarray:
    """`[N, K, 3]` each movable object's position (LIBERO: K = (S - 16) // 7, fixture joints
    after; Meta-World: its two object slots)."""
    if states.shape[1] == MW_STATE:
        return np.stack([states[:, 4:7], states[:, 11:14]], axis=1)
    k = (states.shape[1] - PROPRIO) // 7
    return np.stack([states[:, PROPRIO + 7 * i:PROPRIO + 7 * i + 3] for i in range(k)], axis=1)


def held(states: np.ndarray, t: int, stop: int) -> bool:
    """Whether something moved with the closed hand between steps t and stop (the oracle)."""
    if stop <= t:
        return False
    pos = object_positions(states[t:stop + 1])
    moved = np.linalg.norm(pos - pos[0], axis=-1).max()
    if states.shape[1] == MW_STATE:
        return bool(moved >= MOVE_M)
    k = (states.shape[1] - PROPRIO) // 7
    joints = states[t:stop + 1, PROPRIO + 7 * k:]
    turned = np.abs(joints - joints[0]).max() if joints.shape[1] else 0.0
    return bool(moved >= MOVE_M or turned >= JOINT)


def detector(config) -> object:
    """The controller's event logic alone (`VLSController._execution_events`), without a policy."""
    from vls.control.controller import VLSController
    from vls.rewards.program import RewardProgram, Stage

    c = VLSController.__new__(VLSController)
    c.config, c.grip_closed, c.held, c.closed_steps, c.close_pending = config, False, None, 0, False
    c.executed, c.state, c.closes_judged, c._last_seen = [], None, 0, None
    # a grasp stage that reads no keypoint: a close grasps the nearest object (`_grasp_target`)
    c.program, c.stage = RewardProgram("grasp", [], [Stage("grasp", "", gripper="close")]), 0
    return c


def judge(states: np.ndarray, actions: np.ndarray, config, chunk: int = 8,
          tcp: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> list[tuple[bool, bool]]:
    """`(detector says grasp, oracle says held)` for every close the detector judged in one
    episode, fed `chunk` executed actions at a time as in an episode; `tcp`: the fingertips'
    offset from the state's hand (the suite's `tcp_offset`)."""
    import torch

    pos = object_positions(states)
    hands = states[:, :3] + np.asarray(tcp)
    ctl = detector(config)
    rows = []
    for t in range(chunk, len(states), chunk):
        ctl.state = states[t].astype(np.float32)
        ctl.executed = list(actions[t - chunk:t])
        judged = ctl.closes_judged
        events = ctl._execution_events(torch.tensor(pos[t], dtype=torch.float32),
                                       torch.tensor(hands[t], dtype=torch.float32))
        if ctl.closes_judged == judged:
            continue  # no close was judged in this chunk
        closed_until = t
        while closed_until < len(actions) and actions[closed_until, -1] > 0:
            closed_until += 1
        stop = min(closed_until, t + WINDOW, len(states) - 1)
        rows.append((any(e.value == "gripper_closed" for e in events), held(states, t, stop)))
    return rows


def main() -> int:
    from dataclasses import replace

    from vls.control.controller import ControllerConfig
    from vls.envs.suites import get_suite
    from vls.evaluation.methods import for_suite, get_method

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--suite", default="libero-spatial",
                    help="whose settings: a LIBERO suite (every one has the same Panda and "
                         "settings) or metaworld")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    suite = get_suite(args.suite)
    # the suite's detector: the controller every steered method of the suite runs with
    fingers = for_suite(get_method("vls"), args.suite).controller
    if fingers.finger_gap is None:
        raise SystemExit(f"{args.suite} reads no finger signal (Suite.finger_gap is None)")
    rules = {"fingers": fingers}
    if args.suite.startswith("libero-"):  # its first threshold (the controller's default)
        rules["fingers, 8 mm"] = replace(fingers, hold_gap=ControllerConfig.hold_gap)
    rules["distance 4 cm"] = ControllerConfig()  # the rule before (the hand-keypoint distance)
    report = {}
    for folder in args.folders:
        episodes = [d for path in sorted(Path(folder).glob("*.hdf5"))
                    for d in load_demos(path)[1]]
        for rule, cfg in rules.items():
            cm = {"tp": 0, "fp": 0, "fn": 0, "tn": 0}
            for d in episodes:
                for det, lifted in judge(d.obs["state"], d.actions, cfg,
                                         tcp=suite.tcp_offset):
                    cm[("t" if det == lifted else "f") + ("p" if det else "n")] += 1
            n = sum(cm.values())
            report[f"{folder} ({rule})"] = {
                "episodes": len(episodes), "closes": n, **cm,
                "agreement": round((cm["tp"] + cm["tn"]) / n, 4) if n else None}
    if args.json:
        print(json.dumps(report))
    else:
        print("| demonstrations (rule) | episodes | closes | grasp, held | grasp, not held | "
              "no grasp, held | no grasp, not held | agreement |")
        print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for f, r in report.items():
            print(f"| {f} | {r['episodes']} | {r['closes']} | {r['tp']} | {r['fp']} | {r['fn']} "
                  f"| {r['tn']} | {r['agreement']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
