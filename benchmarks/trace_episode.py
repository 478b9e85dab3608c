"""One episode with the controller's per-chunk trace, for dev-seed diagnosis (issue 19).

    .venv/bin/python benchmarks/trace_episode.py --suite libero-spatial --task TASK \
        --ood position --seed 1020 --method vls [--set lambda_max=14] [--json OUT]

Prints per chunk: stage, the chosen chunk's reward R, lambda, events (gripper, trigger), the
hand's distance to each keypoint the stage's reward reads, the executed gripper command, and
(`truth`, an oracle for diagnosis: never what a method reads) the hand's offset in cm from the
true centre of the grasped object and of the stage's objects.
`--set FIELD=VALUE` overrides a field of the suite (`vls.envs.suites.Suite`: lambda_max,
hold_gap, grasp_distance, ...) for this run only: a dev knob, never a table setting. Use dev
seeds (1000-1999).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", required=True)
    ap.add_argument("--task", required=True)
    ap.add_argument("--ood", default="position")
    ap.add_argument("--seed", type=int, default=1020)
    ap.add_argument("--method", default="vls")
    ap.add_argument("--policy", default=None)
    ap.add_argument("--keypoints", default="grounding")
    ap.add_argument("--set", action="append", default=[], help="FIELD=VALUE on the suite")
    ap.add_argument("--json", default=None, help="write the record with its trace here")
    args = ap.parse_args()

    import vls.envs.suites as suites
    import vls.evaluation.episode as episode
    from vls.evaluation.cli import DEFAULT_POLICY

    changes = {}
    for item in args.set:
        k, v = item.split("=", 1)
        changes[k] = json.loads(v) if not re.fullmatch(r"[A-Za-z_-]+", v) else v
    envs: list = []  # the episode's env, for the oracle columns (diagnosis only)
    original = suites.get_suite

    def patched(name: str):  # for_suite reads vls.envs.suites.get_suite at call time
        suite = dataclasses.replace(original(name), **changes)
        make = suite.make_env

        def make_env(*a, **kw):
            envs.append(make(*a, **kw))
            return envs[-1]

        return dataclasses.replace(suite, make_env=make_env)

    suites.get_suite = episode.get_suite = patched
    programs: list = []
    begin, sample = episode.VLSController.begin, episode.VLSController.sample_chunk

    def traced_begin(self, program, source, **kw):
        programs.append(program)
        # the grasp stages' objects: the first keypoint each "close" stage reads
        self._grasped = [int(re.findall(r"kp\[(\d+)\]", st.source)[0])
                         for st in program.stages if st.gripper == "close"
                         and re.findall(r"kp\[(\d+)\]", st.source)]
        positions = source.positions

        def remember():
            self._last_kp = positions()
            return self._last_kp

        source.positions = remember
        return begin(self, program, source, **kw)

    def traced_sample(self, condition):
        chunk = sample(self, condition)
        hand = np.asarray(self.state[:3]) + np.asarray(self.tcp_offset)
        if len(self.trace) > 1 and "predicted" in self.trace[-2]:  # where the last chunk was
            # decoded to bring the hand after its executed steps, against where it is
            self.trace[-1]["decode_err_cm"] = round(100 * float(np.linalg.norm(
                self.trace[-2]["predicted"] - hand)), 1)
            self.trace[-1]["moved_cm"] = round(100 * float(np.linalg.norm(
                self.trace[-2]["hand"] - hand)), 1)
        import torch

        n = self.cfg.n_action_steps
        path = self.space.decode(chunk[None], torch.tensor(hand, dtype=torch.float32)).positions
        self.trace[-1]["hand"], self.trace[-1]["predicted"] = hand, path[0, n].numpy()
        ids = [int(i) for i in re.findall(r"kp\[(\d+)\]",
                                          self.program.stages[self.trace[-1]["stage"]].source)]
        kp = self._last_kp.numpy()
        self.trace[-1]["distance_cm"] = {i: round(100 * float(np.linalg.norm(kp[i] - hand)), 1)
                                         for i in dict.fromkeys(ids)}
        if ids:  # hand - the first keypoint the stage reads, cm (x right, y away, z up)
            self.trace[-1]["offset_cm"] = [round(100 * float(v), 1) for v in hand - kp[ids[0]]]
        if envs and hasattr(envs[-1], "scene_points"):  # the oracle: hand - the true centre
            # of the objects named in the program's keypoint table (diagnosis only)
            truth = dict(envs[-1].scene_points())
            labels = [k.label for k in self.program.keypoints]
            self.trace[-1]["truth_cm"] = {
                i: [round(100 * float(v), 1) for v in hand - truth[labels[i]]]
                for i in dict.fromkeys(self._grasped + ids) if labels[i] in truth}
        executed = chunk[: self.cfg.n_action_steps, -1]
        self.trace[-1]["grip"] = round(float(executed.mean()), 2)
        self.trace[-1]["grips"] = [round(float(g), 2) for g in executed]  # each executed step
        return chunk

    episode.VLSController.begin, episode.VLSController.sample_chunk = traced_begin, traced_sample
    spec = episode.EpisodeSpec(args.suite, args.task, args.ood, args.seed, args.method,
                               args.policy or DEFAULT_POLICY[args.suite].format(task=args.task),
                               keypoints=args.keypoints)
    rec = episode.run_episode(spec, trace=True)
    print(f"{args.method} {args.task} {args.ood} seed {args.seed} {changes or ''}: success "
          f"{rec['success']} in {rec['steps']} steps, stage_reached {rec.get('stage_reached')}")
    if programs:
        for i, st in enumerate(programs[0].stages):
            print(f"  stage {i} {st.name}: {st.source.splitlines()[-1].strip()[:150]}")
    for row in rec.get("trace", []):
        print(f"  chunk {row['chunk']:2d} stage {row['stage']} R {row.get('reward', np.nan):.2f}"
              f" lam {row.get('lambda', np.nan):5.2f} -> {row.get('next_lambda', 0):5.2f}"
              f" grip {row.get('grip', np.nan):5.2f} cm {row.get('distance_cm')}"
              f" off {row.get('offset_cm')} moved {row.get('moved_cm', np.nan):4.1f}"
              f" decode err {row.get('decode_err_cm', np.nan):4.1f}"
              f" truth {row.get('truth_cm')}"
              f" {','.join(row.get('events', []))}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rec, f, default=lambda o: o.tolist() if isinstance(o, np.ndarray) else str(o))


if __name__ == "__main__":
    main()
