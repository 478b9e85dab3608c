"""Smoke tests of the `vls` command on tiny settings."""

import json
import subprocess
import sys

import pytest

from vls.cli import main

FIELDS = {"base_b1_ms", "base_b16_ms", "steer_b16_ms", "steer_b16_full_ms",
          "denoiser_calls_ratio", "overhead", "steer_b16_program_ms", "steer_b16_plain_ms",
          "containment"}


def test_bench_steering_json(capsys, tmp_path):
    assert main(["bench", "steering", "--json", "--repeats", "1", "--warmup", "0",
                 "--plot", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    for sampler in ("ddim", "flow"):
        row = out[sampler]
        assert set(row) >= FIELDS
        assert all(row[k] > 0 for k in FIELDS)
        assert row["overhead"] == pytest.approx(
            row["steer_b16_ms"] / (row["base_b16_ms"] * row["denoiser_calls_ratio"]))
        assert row["containment"] == pytest.approx(
            row["steer_b16_program_ms"] / row["steer_b16_plain_ms"])
    assert out["ddim"]["denoiser_calls_ratio"] == 4.0  # MCMC 4 for diffusion
    assert out["flow"]["denoiser_calls_ratio"] == 1.0  # 1 for flow
    assert out["machine"]["cpus"] >= 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trace_ddim.png", "trace_flow.png"]
    assert all(p.stat().st_size > 10_000 for p in tmp_path.iterdir())


def test_bench_steering_table(capsys):
    assert main(["bench", "steering", "--repeats", "1", "--warmup", "0"]) == 0
    out = capsys.readouterr().out
    assert "overhead" in out and "ddim" in out and "flow" in out


def test_console_script_and_bad_arguments():
    run = subprocess.run([sys.executable, "-m", "vls.cli", "bench", "steering", "--repeats", "0"],
                         capture_output=True, text=True)
    assert run.returncode == 2 and "must be >= 1" in run.stderr
    run = subprocess.run([sys.executable, "-m", "vls.cli", "--help"], capture_output=True,
                         text=True)
    assert run.returncode == 0 and "bench" in run.stdout
