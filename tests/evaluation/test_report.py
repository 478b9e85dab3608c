"""`vls report`'s statistics and provenance: exact McNemar, pairing, mixed-commit warnings."""

import subprocess
from pathlib import Path

import pytest

from vls.evaluation.harness import code_version
from vls.evaluation.report import mcnemar, paired, provenance, write_report


def test_exact_mcnemar_golden_numbers():
    assert mcnemar(0, 0) == 1.0
    assert mcnemar(5, 0) == pytest.approx(2 / 32)  # all five discordant pairs one way
    assert mcnemar(10, 2) == pytest.approx(2 * (1 + 12 + 66) / 4096)
    assert mcnemar(2, 10) == mcnemar(10, 2)
    assert mcnemar(3, 3) == 1.0


def _rec(method, task, seed, success, commit="a" * 40, dirty=False):
    return {"method": method, "task": task, "seed": seed, "success": success, "ood": "position",
            "group": "g", "suite": "tabletop", "policy": "p", "steps": 10, "chunk_ms": [1.0],
            "commit": commit, "dirty": dirty}


def test_pairs_are_matched_by_task_and_seed():
    recs = [_rec("vls", "t", s, True) for s in range(6)]
    recs += [_rec("base", "t", s, s == 0) for s in range(6)]
    recs += [_rec("base", "other", 0, True)]  # no vls episode to pair with
    assert paired(recs, "vls", "base") == (6, 5, 0, pytest.approx(0.0625))
    assert paired(recs, "base", "vls")[1:3] == (0, 5)


def test_report_has_paired_tests_and_flags_mixed_commits(tmp_path):
    import json

    recs = [_rec("vls", "t", s, True) for s in range(4)]
    recs += [_rec("base", "t", s, False, commit="b" * 40, dirty=True) for s in range(4)]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    text = write_report(tmp_path, figures=False).read_text()
    assert "Paired exact McNemar" in text and "| base | 0 / 4 (4), 0.125 |" in text
    assert "2 different commits" in text and "uncommitted changes" in text
    one = provenance(recs[:4])
    assert one == ["Code: commit `aaaaaaaaaaaa`."]
    labelled = [dict(r, keypoint_source="oracle") for r in recs[:4]]
    labelled += [dict(_rec("no-prior", "t", 0, True), keypoint_source="grounding")]
    assert provenance(labelled)[-1] == ("Keypoints: grounded from RGB-D for no-prior; oracle "
                                        "(exact simulator state) for vls.")


def test_records_name_the_commit_they_ran_on():
    v = code_version()
    head = subprocess.run(["git", "-C", str(Path(__file__).parent), "rev-parse", "HEAD"],
                          capture_output=True, text=True)
    if head.returncode != 0:
        assert v == {"commit": "unknown", "dirty": None}
    else:
        assert v["commit"] == head.stdout.strip() and isinstance(v["dirty"], bool)
