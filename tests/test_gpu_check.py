"""The offline GPU check's CPU dry run: every stage, at toy sizes, into one JSON."""

import json
import os
import subprocess
from pathlib import Path

import pytest
import torch

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "gpu_check.sh"


def run_check(out: Path, **variables: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", **variables}
    return subprocess.run(
        ["bash", str(SCRIPT), str(out)], env=env, capture_output=True, text=True, timeout=600
    )


def test_the_dry_run_times_every_stage_into_one_json(tmp_path):
    result = run_check(tmp_path / "check", DEVICE="cpu", TINY="1")
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads((tmp_path / "check" / "gpu_check.json").read_text())
    assert report["device"] == "cpu" and report["tiny"] and report["gpu"] is None
    for rate in (
        "generator_images_per_s",
        "dynamics_steps_per_s",
        "synthetic_bf16_frames_per_s",
        "latent_iql_updates_per_s",
    ):
        assert report["timings"][rate] > 0, rate
    stages = {"check_env", "dataset", "generator", "dynamics", "synthetic_bf16", "latent_iql"}
    assert set(report["stage_seconds"]) == stages
    assert report["compute"]["tf32_matmul"] is False


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has the GPU asked for")
def test_a_gpu_asked_for_and_not_there_stops_the_check_instead_of_using_the_cpu(tmp_path):
    result = run_check(tmp_path / "check", DEVICE="cuda")
    assert result.returncode != 0
    assert "not running on the CPU" in result.stderr
    assert not (tmp_path / "check").exists()
