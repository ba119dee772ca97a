"""Data-parallel training under torchrun: 2 CPU ranks (gloo) against one process."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

from s2p_gym.models.generator import S2PGenerator
from s2p_gym.training import distributed

DATASET = "s2p/cartpole-swingup-random"
# Tolerance of 2 ranks against 1 process with the same global batch: the gradients differ
# only by the order of float sums (the shards' means averaged against one mean).
ATOL = 1e-5


def run_cli(args: list[str], env: dict, ranks: int = 1) -> subprocess.CompletedProcess:
    launcher = [sys.executable, "-m", "s2p_gym"]
    if ranks > 1:
        launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
        launcher += ["--nproc_per_node", str(ranks), "-m", "s2p_gym"]
    result = subprocess.run([*launcher, *args], env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    return result


@pytest.fixture
def dataset_env(tmp_path, tiny_cartpole_root):
    """The environment of a CLI run on a copy of the session's tiny cartpole dataset."""
    shutil.copytree(tiny_cartpole_root, tmp_path / "minari")
    return {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "minari"), "OMP_NUM_THREADS": "1"}


def eta_args(out, steps: int, *extra: str) -> list[str]:
    args = ["train", "eta", "--dataset", DATASET, "--out", str(out), "--steps", str(steps)]
    args += ["--batch-size", "16", "--eval-every", "100", "--eval-episodes", "1"]
    args += ["--log-every", "2"]  # logs between the checkpoints, on rank 0 alone
    return [*args, "--checkpoint-every", "5", "--iql.hidden", "16", "--threads", "1", *extra]


def test_two_ranks_follow_one_process_with_the_same_global_batch_and_resume(tmp_path, dataset_env):
    # The 2-rank run stops half-way and resumes: one launch fewer than a straight run beside a
    # resumed one, and the same two checks (ranks follow one process, resume continues).
    single, double = tmp_path / "single", tmp_path / "double"
    run_cli(eta_args(single, 10), dataset_env)
    run_cli(eta_args(double, 5), dataset_env, ranks=2)
    output = run_cli(eta_args(double, 10, "--resume"), dataset_env, ranks=2).stdout
    assert output.count("eta: 10 steps") == 1  # rank 0 alone reports

    expected = load_file(str(single / "policy.safetensors"))
    weights = load_file(str(double / "policy.safetensors"))
    assert weights.keys() == expected.keys()
    for name, value in expected.items():
        np.testing.assert_allclose(weights[name], value, atol=ATOL, err_msg=name)
    summary = json.loads((double / "summary.json").read_text())
    assert summary["ranks"] == 2 and summary["steps"] == 10
    # One writer: the checkpoints and eval log of one run, no staging left by another rank.
    assert [p.name for p in (single / "checkpoints").iterdir()] == sorted(
        p.name for p in (double / "checkpoints").iterdir()
    )
    rows = (double / "eval.csv").read_text().splitlines()[1:]
    assert [row.split(",")[0] for row in rows] == ["5", "10"]  # each sitting's end, once
    rows = (double / "train.csv").read_text().splitlines()[1:]
    assert [row.split(",")[0] for row in rows] == ["2", "4", "6", "8", "10"]


def test_a_batch_that_does_not_split_over_the_ranks_is_refused(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    assert distributed.shard_size(16) == 8
    rows = distributed.shard({"a": np.arange(16), "b": np.arange(32).reshape(16, 2)})
    np.testing.assert_array_equal(rows["a"], np.arange(8, 16))
    assert rows["b"].shape == (8, 2) and not distributed.is_main()
    with pytest.raises(ValueError, match="multiple of 2"):
        distributed.shard_size(15)


def test_one_process_is_untouched():
    assert distributed.world_size() == 1 and distributed.is_main()
    batch = {"a": np.arange(5)}
    assert distributed.shard(batch) is batch
    assert distributed.agree(True) and not distributed.agree(False)


def test_the_generator_on_two_ranks_follows_one_process(tmp_path, dataset_env):
    def generator_args(out) -> list[str]:
        args = ["train", "generator", "--dataset", DATASET, "--out", str(out), "--steps", "3"]
        args += ["--batch-size", "4", "--unroll", "2", "--w-dim", "8", "--base-channels", "4"]
        args += ["--max-channels", "8", "--mat-hidden", "4", "--no-pose-maps"]
        args += ["--no-image-encoder", "--no-image-skips", "--precision", "fp32"]
        return [*args, "--holdout-fraction", "0.34", "--threads", "1"]

    single, double = tmp_path / "single", tmp_path / "double"
    run_cli(generator_args(single), dataset_env)
    run_cli(generator_args(double), dataset_env, ranks=2)
    # Compared by what they draw, not weight by weight: a bias in front of an instance norm
    # has no gradient but rounding noise, which Adam's first steps scale to +-lr either way.
    expected, trained = (S2PGenerator.load(folder) for folder in (single, double))
    torch.manual_seed(0)
    state = torch.randn(4, expected.config.state_dim)
    previous = torch.rand(4, 3, 16, 16) * 2 - 1
    with torch.no_grad():
        np.testing.assert_allclose(trained(state, previous), expected(state, previous), atol=1e-4)
    summary = json.loads((double / "summary.json").read_text())
    assert summary["ranks"] == 2 and summary["steps"] == 3


def test_the_latent_model_trains_and_resumes_on_two_ranks(tmp_path, dataset_env):
    out = tmp_path / "latent"
    args = ["train", "latent", "--dataset", DATASET, "--out", str(out), "--batch-size", "4"]
    args += ["--sequence-length", "4", "--feature-dim", "16", "--z1-dim", "4", "--z2-dim", "8"]
    args += ["--hidden", "16", "--checkpoint-every", "3", "--holdout-fraction", "0.34"]
    run_cli([*args, "--steps", "3"], dataset_env, ranks=2)
    run_cli([*args, "--steps", "6", "--resume"], dataset_env, ranks=2)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ranks"] == 2 and summary["steps"] == 6
    rows = (out / "log.csv").read_text().splitlines()[1:]
    assert [row.split(",")[0] for row in rows] == ["3", "6"]


def test_an_experiment_cell_trains_each_run_on_two_ranks(tmp_path, dataset_env):
    from s2p_gym.models.latent import LatentModel, LatentModelConfig

    sizes = {"feature_dim": 16, "z1_dim": 4, "z2_dim": 8, "hidden": 16}
    LatentModel(LatentModelConfig(action_dim=1, image_size=16, **sizes)).save(tmp_path / "latent")
    env = {**dataset_env, "S2P_GYM_FEATURE_CACHE": str(tmp_path / "cache")}
    out = tmp_path / "cell"
    args = ["experiment", DATASET, "--latent-model", str(tmp_path / "latent"), "--seeds", "2"]
    args += ["--variants", "real", "--steps", "4", "--eval-every", "4", "--eval-episodes", "1"]
    args += ["--iql.hidden", "8", "--batch-size", "16", "--out", str(out)]
    output = run_cli(args, env, ranks=2).stdout
    assert output.count("# Offline RL on") == 1  # rank 0 alone reports the table
    results = json.loads((out / "results.json").read_text())
    assert [run["seed"] for run in results["variants"]["real"]["runs"]] == [0, 1]
    for seed in (0, 1):
        summary = json.loads((out / "real" / f"seed{seed}" / "summary.json").read_text())
        assert summary["ranks"] == 2 and np.isfinite(summary["final_return_mean"])


def test_the_experiment_joins_the_process_group_before_its_first_barrier(tmp_path, monkeypatch):
    from s2p_gym.offline.experiment import ExperimentConfig, run_experiment
    from s2p_gym.training.run import RunConfig

    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    calls = []

    class Stop(Exception):
        pass

    def barrier():
        calls.append("barrier")
        raise Stop

    monkeypatch.setattr(distributed, "init", lambda device: calls.append("init") or device)
    monkeypatch.setattr(distributed, "barrier", barrier)
    config = ExperimentConfig(
        dataset=DATASET, variants=("real",), run=RunConfig(out=str(tmp_path), device="cpu")
    )
    with pytest.raises(Stop):
        run_experiment(config)
    assert calls == ["init", "barrier"]


def test_the_process_group_outwaits_rank_0_evaluating_alone(monkeypatch):
    import datetime

    joined = {}
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setattr(torch.distributed, "is_initialized", lambda: False)
    monkeypatch.setattr(
        torch.distributed,
        "init_process_group",
        lambda backend, **kw: joined.update(kw, backend=backend),
    )
    assert distributed.init(torch.device("cpu")) == torch.device("cpu")
    assert joined["backend"] == "gloo" and joined["timeout"] >= datetime.timedelta(hours=1)
