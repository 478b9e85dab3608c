"""`vls eval` harness: records, resume after a kill, backends agree, summary, report, CLI."""

import json
import subprocess
import sys

import pytest

pytest.importorskip("mujoco")

from vls.evaluation import harness
from vls.evaluation.episode import EpisodeSpec, run_episode
from vls.evaluation.methods import MethodError, get_method, parse_methods

POLICY = "tabletop-play-diffusion"
TIMINGS = ("chunk_ms",)


def _specs(methods=("base", "vls"), episodes=2, tasks=("press-button", "lift-red")):
    return harness.plan("tabletop", list(tasks), "position", list(methods), episodes, 7, POLICY,
                        max_steps=16)


def _strip(rec):
    return {k: v for k, v in rec.items() if k not in TIMINGS}


def test_record_fields():
    rec = run_episode(EpisodeSpec("tabletop", "lift-red", "position", 3, "vls", POLICY,
                                  max_steps=16), trace=True)
    for key in ("method", "task", "group", "instruction", "seed", "success", "steps",
                "chunk_ms", "reward_synthesis_calls", "completed", "stages", "trace"):
        assert key in rec
    assert rec["steps"] == 16 and len(rec["chunk_ms"]) == 2 and rec["reward_synthesis_calls"] == 1
    assert rec["stages"] == 2 and rec["program_error"] is None
    assert rec["keypoint_source"] == "oracle"  # the default keypoints are the simulator's
    assert [r["chunk"] for r in rec["trace"]] == [0, 1]
    json.dumps(rec)


def test_uncompilable_instruction_is_recorded_and_run_unsteered():
    rec = run_episode(EpisodeSpec("tabletop", "lift-red", "none", 3, "vls", POLICY,
                                  "juggle three oranges", max_steps=8))
    assert "cannot compile" in rec["program_error"] and rec["stages"] == 0
    assert rec["instruction"] == "juggle three oranges"


def test_kill_and_resume_loses_and_repeats_nothing(tmp_path):
    specs = _specs()
    calls = []

    def die_after_three(rec):
        calls.append(rec)
        if len(calls) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        harness.evaluate(specs, tmp_path, progress=False, on_record=die_after_three)
    path = tmp_path / "episodes.jsonl"
    assert len(harness.read_records(path)) == 3
    with path.open("a") as f:
        f.write('{"method": "vls", "task": "lift-r')  # a line torn by the kill
    recs = harness.evaluate(specs, tmp_path, progress=False)
    keys = [harness.record_key(r) for r in harness.read_records(path)]
    assert len(keys) == len(set(keys)) == len(specs) == len(recs)
    assert sorted(keys) == sorted(s.key() for s in specs)
    again = harness.evaluate(specs, tmp_path, progress=False)  # nothing left to run
    assert len(harness.read_records(path)) == len(specs) and len(again) == len(specs)


def test_a_grounded_run_keys_its_unsteered_episodes_as_they_are_recorded():
    """`base` and `dynaguide` read no keypoints and record none: a `--keypoints grounding` run
    (the default) must find them done on resume, not run them again and drop them."""
    for method, reads in (("base", False), ("dynaguide", False), ("vls", True), ("itps", True)):
        spec = EpisodeSpec("tabletop", "lift-red", "none", 3, method, POLICY,
                           keypoints="grounding")
        rec = {"method": method, "task": "lift-red", "ood": "none", "seed": 3,
               "policy": POLICY, **({"keypoints": "grounding"} if reads else {})}
        assert harness.record_key(rec) == spec.key()


def test_process_pool_matches_in_process(tmp_path):
    specs = _specs(episodes=1)
    one = harness.evaluate(specs, tmp_path / "one", workers=1, progress=False)
    two = harness.evaluate(specs, tmp_path / "two", workers=2, progress=False)
    key = harness.record_key
    assert sorted(map(_strip, one), key=key) == sorted(map(_strip, two), key=key)


def test_summary_shape_and_rates():
    recs = [{"method": "vls", "task": t, "group": g, "success": s, "chunk_ms": [1.0, 3.0]}
            for t, g, s in (("a", "movable", True), ("a", "movable", False),
                            ("b", "articulated", True))]
    s = harness.summarize(recs, "tabletop", "position")
    m = s["methods"]["vls"]
    assert s["suite"] == "tabletop" and s["ood"] == "position"
    assert m["episodes"] == 3 and m["success"] == pytest.approx(2 / 3)
    assert m["by_task"] == {"a": 0.5, "b": 1.0}
    assert m["by_group"] == {"articulated": 1.0, "movable": 0.5} and m["chunk_ms_median"] == 2.0
    lo, hi = harness.wilson(8, 10)
    assert lo == pytest.approx(0.490, abs=1e-3) and hi == pytest.approx(0.943, abs=1e-3)


def test_methods_parse_and_refuse_unknown():
    assert parse_methods("base,vls", "1,5") == ["base", "vls", "vls-p1", "vls-p5"]
    assert get_method("vls-p1").steering.fk is False
    assert get_method("vls-no-grad").steering.guidance_scale == 0.0
    assert get_method("itps-target").program == "target"
    assert not get_method("itps-target").steering.fk
    assert get_method("itps").program == "itps" and get_method("itps").particles == 1
    assert get_method("itps-b10").particles == 10
    with pytest.raises(MethodError, match="unknown method"):
        parse_methods("vls,magic")
    with pytest.raises(MethodError, match="integers"):
        parse_methods("vls", "1,two")


def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "vls.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_cli_eval_report_and_video(tmp_path):
    out = tmp_path / "run"
    run = _cli("eval", "--suite", "tabletop", "--tasks", "press-button", "--ood", "position",
               "--methods", "base,vls-no-fk", "--particles", "1,2", "--episodes", "1",
               "--max-steps", "16", "--out", str(out), "--video", "--json")
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert set(summary["methods"]) == {"base", "vls-no-fk", "vls-p1", "vls-p2"}
    assert all(0 <= m["success"] <= 1 for m in summary["methods"].values())
    assert len(list((out / "videos").glob("*.mp4"))) == 4
    run = _cli("report", str(out))
    assert run.returncode == 0, run.stderr
    text = (out / "report.md").read_text()
    assert "| vls-no-fk |" in text and "particles_position.png" in text
    for fig in ("success_per_task_position.png", "particles_position.png"):
        assert (out / fig).stat().st_size > 1000
    bad = _cli("eval", "--suite", "tabletop", "--tasks", "fly", "--out", str(out))
    assert bad.returncode == 1 and "unknown tabletop task" in bad.stderr
    bad = _cli("report", str(tmp_path / "empty"))
    assert bad.returncode == 1 and "no episodes" in bad.stderr


def test_cli_demo_smoke(tmp_path):
    run = _cli("demo", "--tasks", "press-button", "--episodes", "1", "--max-steps", "16",
               "--workers", "1", "--out", str(tmp_path / "demo"))
    assert run.returncode == 0, run.stderr
    assert all(m in run.stdout for m in ("base", "no-prior", "vls"))
    assert (tmp_path / "demo" / "report.md").exists()
    assert len(list((tmp_path / "demo" / "videos").glob("*.mp4"))) == 2


def test_ray_backend_matches_the_process_backend(tmp_path):
    pytest.importorskip("ray")
    specs = _specs(methods=("vls",), episodes=1)
    local = harness.evaluate(specs, tmp_path / "local", workers=1, progress=False)
    on_ray = harness.evaluate(specs, tmp_path / "ray", workers=2, backend="ray", progress=False)
    key = harness.record_key
    a, b = sorted(map(_strip, local), key=key), sorted(map(_strip, on_ray), key=key)
    diff = [(x["task"], k, x.get(k), y.get(k)) for x, y in zip(a, b, strict=True)
            for k in sorted(set(x) | set(y)) if x.get(k) != y.get(k)]
    assert not diff, diff


def test_itps_objective_is_one_reach_to_the_instruction_s_target():
    from vls.control import StateKeypoints
    from vls.envs.tabletop.env import TabletopEnv
    from vls.evaluation.episode import target_program
    from vls.rewards.compiler import compile_instruction

    env = TabletopEnv("push-blue-left")
    env.reset(seed=1)
    table = StateKeypoints(env).table()
    program = compile_instruction("push the blue cube to the left", table)
    itps = target_program(program, 16)
    blue = next(k.id for k in table if k.label == "blue cube")
    assert len(itps.stages) == 1 and f"kp[{blue}]" in itps.stages[0].source
    assert itps.stages[0].advance == 1.0 and itps.stages[0].reinforce == 0.0  # never switches


def test_the_offline_compiler_reads_every_grounded_keypoint(monkeypatch):
    """The compiler takes a tall object's grasp and release heights from its surface points
    (`scene.Scene.half_height`): the table it gets must hold them, as a VLM's does."""
    import vls.evaluation.episode as episode

    class Seen(Exception):
        pass

    def source(env, suite, keypoints, kinds):
        raise Seen(kinds)

    monkeypatch.setattr(episode, "keypoint_source", source)
    spec = EpisodeSpec("tabletop", "lift-red", "position", 3, "vls", POLICY, keypoints="grounding")
    with pytest.raises(Seen) as seen:
        episode._reasoning(spec, get_method("vls"), None, None, "lift the red cube", {})
    assert seen.value.args[0] == ("centre", "surface")
