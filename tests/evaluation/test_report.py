"""`vls report`'s statistics and provenance: exact McNemar, pairing, mixed-commit warnings."""

import subprocess
from pathlib import Path

import pytest

from vls.evaluation.harness import code_version
from vls.evaluation.report import label_sources, mcnemar, paired, provenance, write_report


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


def test_oracle_rows_of_a_grounded_method_are_their_own_paired_row(tmp_path):
    """A table joined with its oracle rows (the same method from exact state): the oracle
    episodes are "vls (oracle)", paired with the grounded vls by task and seed; a method that
    ran from one source only keeps its name."""
    import json

    recs = [dict(_rec("vls", "t", s, s < 2), keypoint_source="grounding") for s in range(4)]
    recs += [dict(_rec("vls", "t", s, True), keypoint_source="oracle") for s in range(4)]
    recs += [dict(_rec("dynaguide", "t", s, False), keypoint_source="oracle") for s in range(4)]
    named = label_sources(recs)
    assert sorted({r["method"] for r in named}) == ["dynaguide", "vls", "vls (oracle)"]
    assert paired(named, "vls (oracle)", "vls") == (4, 2, 0, 0.5)
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    text = write_report(tmp_path, figures=False).read_text()
    assert "| vls (oracle) | 100% (4/4" in text and "| vls | 50% (2/4" in text


def test_records_name_the_commit_they_ran_on():
    v = code_version()
    head = subprocess.run(["git", "-C", str(Path(__file__).parent), "rev-parse", "HEAD"],
                          capture_output=True, text=True)
    if head.returncode != 0:
        assert v == {"commit": "unknown", "dirty": None}
    else:
        assert v["commit"] == head.stdout.strip() and isinstance(v["dirty"], bool)
