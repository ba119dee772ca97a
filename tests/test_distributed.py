"""Data-parallel training under torchrun: 2 CPU ranks (gloo) against one process."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

from s2p_gym.cli import main
from s2p_gym.models.generator import S2PGenerator
from s2p_gym.training import distributed

DATASET = "s2p/cartpole-swingup-random"
# Tolerance of 2 ranks against 1 process with the same global batch: the gradients differ
# only by the order of float sums (the shards' means averaged against one mean).
ATOL = 1e-5


LATENT_SIZES = {"feature_dim": 16, "z1_dim": 4, "z2_dim": 8, "hidden": 16}


def eta_args(out, steps: int, *extra: str) -> list[str]:
    args = ["train", "eta", "--dataset", DATASET, "--out", str(out), "--steps", str(steps)]
    args += ["--batch-size", "16", "--eval-every", "100", "--eval-episodes", "1"]
    args += ["--log-every", "2"]  # logs between the checkpoints, on rank 0 alone
    return [*args, "--checkpoint-every", "5", "--iql.hidden", "16", "--threads", "1", *extra]


def generator_args(out) -> list[str]:
    args = ["train", "generator", "--dataset", DATASET, "--out", str(out), "--steps", "3"]
    args += ["--batch-size", "4", "--unroll", "2", "--w-dim", "8", "--base-channels", "4"]
    args += ["--max-channels", "8", "--mat-hidden", "4", "--no-pose-maps"]
    args += ["--no-image-encoder", "--no-image-skips", "--precision", "fp32"]
    return [*args, "--holdout-fraction", "0.34", "--threads", "1"]


def latent_args(out, steps: int, *extra: str) -> list[str]:
    args = ["train", "latent", "--dataset", DATASET, "--out", str(out), "--batch-size", "4"]
    args += ["--sequence-length", "4", "--feature-dim", "16", "--z1-dim", "4", "--z2-dim", "8"]
    args += ["--hidden", "16", "--checkpoint-every", "3", "--holdout-fraction", "0.34"]
    return [*args, "--steps", str(steps), *extra]


def experiment_args(latent, out) -> list[str]:
    args = ["experiment", DATASET, "--latent-model", str(latent), "--seeds", "2"]
    args += ["--variants", "real", "--steps", "4", "--eval-every", "4", "--eval-episodes", "1"]
    return [*args, "--iql.hidden", "8", "--batch-size", "16", "--out", str(out)]


@dataclasses.dataclass
class TwoRanks:
    """What the one torchrun launch left: its folder (the Minari root and every run in it) and
    the launch's output, both ranks' together."""

    folder: Path
    stdout: str


@pytest.fixture(scope="module")
def two_ranks(tiny_cartpole_root, tmp_path_factory) -> TwoRanks:
    """Every 2-rank scenario below in one torchrun launch (each rank starting up costs more
    than these runs): eta stopped half-way and resumed, the generator, the latent model
    stopped and resumed, and an experiment cell of two runs."""
    from s2p_gym.models.latent import LatentModel, LatentModelConfig

    folder = tmp_path_factory.mktemp("two_ranks")
    shutil.copytree(tiny_cartpole_root, folder / "minari")
    latent_model = LatentModel(LatentModelConfig(action_dim=1, image_size=16, **LATENT_SIZES))
    latent_model.save(folder / "latent_model")
    commands = [
        eta_args(folder / "eta", 5),
        eta_args(folder / "eta", 10, "--resume"),
        generator_args(folder / "generator"),
        latent_args(folder / "latent", 3),
        latent_args(folder / "latent", 6, "--resume"),
        experiment_args(folder / "latent_model", folder / "cell"),
    ]
    env = {
        **os.environ,
        "MINARI_DATASETS_PATH": str(folder / "minari"),
        "S2P_GYM_FEATURE_CACHE": str(folder / "cache"),
        "OMP_NUM_THREADS": "1",
    }
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    launcher += ["--nproc_per_node", "2", str(Path(__file__).parent / "run_commands.py")]
    arguments = [json.dumps([str(word) for word in command]) for command in commands]
    result = subprocess.run(
        [*launcher, *arguments], env=env, capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return TwoRanks(folder, result.stdout)


def test_two_ranks_follow_one_process_with_the_same_global_batch_and_resume(
    tmp_path, tiny_cartpole, two_ranks
):
    # The 2-rank run stopped half-way and resumed: the same two checks as a straight run beside
    # a resumed one (ranks follow one process, resume continues).
    single, double = tmp_path / "single", two_ranks.folder / "eta"
    assert main(eta_args(single, 10)) == 0
    assert two_ranks.stdout.count("eta: 10 steps") == 1  # rank 0 alone reports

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


def test_the_generator_on_two_ranks_follows_one_process(tmp_path, tiny_cartpole, two_ranks):
    single, double = tmp_path / "single", two_ranks.folder / "generator"
    assert main(generator_args(single)) == 0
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


def test_the_latent_model_trains_and_resumes_on_two_ranks(two_ranks):
    out = two_ranks.folder / "latent"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ranks"] == 2 and summary["steps"] == 6
    rows = (out / "log.csv").read_text().splitlines()[1:]
    assert [row.split(",")[0] for row in rows] == ["3", "6"]


def test_an_experiment_cell_trains_each_run_on_two_ranks(two_ranks):
    out = two_ranks.folder / "cell"
    assert two_ranks.stdout.count("# Offline RL on") == 1  # rank 0 alone reports the table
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
