"""`trace_episode.py` with the keypoint tracker's view per chunk, for dev-seed diagnosis.

    .venv/bin/python benchmarks/trace_tracker.py --suite libero-object \
        --task pick-up-the-orange-juice-and-place-it-in-the-basket --ood position --seed 1020 \
        --json OUT.json [--log TRACK.json]

Takes trace_episode.py's arguments. Every call of `vls.grounding.keypoints.track` is logged to
`--log` (default runs/traces/tracklog.json), one entry per chunk: for each object's cleaned
cloud, its point count, whether `still` judged it unmoved (and the median distance, mm, to the
cloud its keypoints were placed on), its box (cm, world frame), and the centre keypoints after
tracking (cm). Set beside the trace's `hand` and `truth_cm` it tells a moved object from a
drifting keypoint (the orange juice carton knocked over, BENCHMARKS.md). Dev seeds only.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

import vls.grounding.keypoints as K
import vls.grounding.pipeline as P


def _cm(v) -> list[float]:
    return [round(100 * float(x), 1) for x in v]


def main() -> None:
    argv = sys.argv[1:]
    log_path = Path("runs/traces/tracklog.json")
    if "--log" in argv:
        i = argv.index("--log")
        log_path = Path(argv[i + 1])
        del argv[i:i + 2]
    from scipy.spatial import cKDTree

    log: list[dict] = []
    original = K.track

    def track(keypoints, clouds, config, last=None):
        before = {c.label: None if last is None or c.label not in last else last[c.label].copy()
                  for c in clouds}
        out = original(keypoints, clouds, config, last)
        row: dict = {}
        for raw in clouds:
            c = K.clean(raw, config)
            if len(c.points) < config.min_points:
                row[c.label] = "too few points"
                continue
            old = before.get(c.label)
            med = None if old is None else float(np.median(cKDTree(old).query(c.points, k=1)[0]))
            row[c.label] = dict(n=len(c.points), still=None if old is None else med < K.STILL_M,
                                median_mm=None if med is None else round(1000 * med, 1),
                                lo=_cm(c.points.min(0)), hi=_cm(c.points.max(0)))
        log.append(dict(clouds=row, centres={k.object: _cm(k.xyz) for k in out
                                             if k.kind == "centre"}))
        return out

    K.track = P.track = track
    sys.argv = ["trace_episode.py", *argv]
    sys.path.insert(0, str(Path(__file__).parent))
    import trace_episode

    try:
        trace_episode.main()
    finally:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        log_path.write_text(json.dumps(log))


if __name__ == "__main__":
    main()
