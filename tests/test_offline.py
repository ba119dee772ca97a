"""Offline RL: learners, evaluation, training loop, experiment runner, exports and plots.

Everything runs on tiny in-memory data (32 px frames, two short episodes, nets a few dozen
units wide) so that the file stays well under a minute on two shared cores.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from s2p_gym.data.loader import OfflineData, load_offline_data
from s2p_gym.envs.wrappers import FrameStacker
from s2p_gym.io import write_json
from s2p_gym.offline.adapters import d3rlpy_arrays, export_arrays, load_npz, to_d3rlpy, to_npz
from s2p_gym.offline.algorithms import (
    BCConfig,
    CQLConfig,
    IQLConfig,
    load_algorithm,
    make_algorithm,
)
from s2p_gym.offline.encoder import PixelEncoder, random_shift
from s2p_gym.offline.evaluation import evaluate_policy
from s2p_gym.offline.experiment import (
    PAPER_TABLE1,
    VARIANT_DATASETS,
    ExperimentConfig,
    parse_dataset,
    run_experiment,
)
from s2p_gym.offline.train import OfflineTrainConfig, read_eval_log, train
from s2p_gym.plot import PALETTE, Series, line_plot, nice_ticks
from s2p_gym.tasks import get_task, normalized_score
from s2p_gym.training.run import RunConfig

SIZE = 32
TINY = {"hidden": 32, "feature_dim": 16, "encoder_channels": 8}
CONFIGS = {"bc": BCConfig, "iql": IQLConfig, "cql": CQLConfig}


def tiny_data(
    episodes: int = 2, steps: int = 12, seed: int = 0, terminal_last: bool = False
) -> OfflineData:
    """Flat-coloured frames whose colour decides the action (a learnable target): the
    action of frame t is its red and green levels mapped to [-1, 1]; reward 1 everywhere."""
    rng = np.random.default_rng(seed)
    frame_count = episodes * (steps + 1)
    colours = rng.integers(0, 256, (frame_count, 3)).astype(np.uint8)
    frames = np.broadcast_to(colours[:, :, None, None], (frame_count, 3, SIZE, SIZE)).copy()
    episode_start = np.repeat(np.arange(episodes) * (steps + 1), steps + 1)
    obs_index = np.concatenate([np.arange(steps) + e * (steps + 1) for e in range(episodes)])
    actions = colours[obs_index, :2].astype(np.float32) / 127.5 - 1.0
    terminals = np.zeros(len(obs_index), bool)
    timeouts = np.zeros(len(obs_index), bool)
    timeouts[steps - 1 :: steps] = True
    if terminal_last:
        terminals[-1], timeouts[-1] = True, False
    return OfflineData(
        frames_chw=frames,
        states=rng.normal(size=(frame_count, 4)).astype(np.float32),
        episode_start=episode_start.astype(np.int64),
        obs_index=obs_index.astype(np.int64),
        actions=actions,
        rewards=np.ones(len(obs_index), np.float32),
        terminals=terminals,
        timeouts=timeouts,
    )


def fake_evaluator(algorithm, step):
    """A fixed-return evaluation (no env): return 2.1 + 9.039 * step on reacher-easy."""
    episode_return = 2.1 + 9.039 * step
    return {
        "return_mean": episode_return,
        "return_std": 1.0,
        "normalized_score": normalized_score("reacher-easy", episode_return),
        "normalized_std": 100.0 / (906.0 - 2.1),
    }


# -- encoder and augmentation ---------------------------------------------------------------


def test_random_shift_is_a_replicate_pad_and_crop():
    generator = torch.Generator().manual_seed(0)
    images = torch.randint(0, 256, (6, 9, 16, 16), dtype=torch.uint8)
    shifted = random_shift(images, 4, generator)
    assert shifted.shape == images.shape and shifted.dtype == torch.uint8
    padded = F.pad(images.float(), (4, 4, 4, 4), mode="replicate").byte()
    for i in range(len(images)):
        crops = [padded[i, :, y : y + 16, x : x + 16] for y in range(9) for x in range(9)]
        assert any(torch.equal(shifted[i], crop) for crop in crops)
    again = random_shift(images, 4, torch.Generator().manual_seed(0))
    assert torch.equal(shifted, again)  # seeded through the generator
    assert torch.equal(random_shift(images, 0, generator), images)


def test_encoder_shapes_at_several_sizes():
    for size in (32, 64, 84):
        encoder = PixelEncoder(9, size, channels=8, feature_dim=16)
        features = encoder(torch.zeros(2, 9, size, size, dtype=torch.uint8))
        assert features.shape == (2, 16) and features.abs().max() <= 1


# -- learners ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("algo", "loss_key", "overrides"),
    [
        ("bc", "bc_mse", {"lr": 3e-3}),
        # gamma 0 makes the critic's target the constant reward: its loss must fall.
        ("iql", "critic", {"lr_q": 3e-3, "gamma": 0.0}),
        ("cql", "bellman", {"lr_q": 3e-3, "gamma": 0.0}),
    ],
)
def test_learner_losses_are_finite_and_fall(algo, loss_key, overrides):
    data = tiny_data()
    torch.manual_seed(0)
    learner = make_algorithm(algo, (9, SIZE, SIZE), 2, CONFIGS[algo](**TINY, **overrides), seed=0)
    rng = np.random.default_rng(0)
    history = []
    for _ in range(60):
        losses = learner.update(data.sample(32, rng, 3))
        assert all(np.isfinite(v) for v in losses.values()), losses
        history.append(losses[loss_key])
    assert np.mean(history[-5:]) < 0.5 * np.mean(history[:5]), history
    action = learner.act(data.batch(np.arange(3))["pixels"][0])
    assert action.shape == (2,) and action.dtype == np.float32 and np.all(np.abs(action) <= 1)
    assert learner.act(data.batch(np.arange(3))["pixels"]).shape == (3, 2)


def test_the_critics_per_state_query_is_the_plain_query_on_repeated_states():
    from s2p_gym.models.actor_critic import TwinCritic

    torch.manual_seed(0)
    critic = TwinCritic(5, 2, 16)
    states, actions = torch.randn(4, 5), torch.rand(4, 7, 2) * 2 - 1
    repeated = critic(states.repeat_interleave(7, dim=0), actions.reshape(28, 2))
    for fast, plain in zip(critic.per_state(states, actions), repeated, strict=True):
        torch.testing.assert_close(fast, plain.view(4, 7))


def test_learner_save_and_load_act_the_same(tmp_path):
    data = tiny_data()
    for algo in ("bc", "iql", "cql"):
        config = CONFIGS[algo](**TINY, augment=False)
        learner = make_algorithm(algo, (9, SIZE, SIZE), 2, config)
        learner.update(data.sample(8, np.random.default_rng(0), 3))
        learner.save(tmp_path, algo)
        loaded = load_algorithm(tmp_path, algo)
        assert loaded.config == config
        pixels = data.batch(np.arange(4))["pixels"]
        np.testing.assert_array_equal(loaded.act(pixels), learner.act(pixels))


def test_a_policy_file_of_the_layout_before_0_1_0_is_refused_naming_the_release(tmp_path):
    learner = make_algorithm("bc", (9, SIZE, SIZE), 2, BCConfig(**TINY))
    learner.save(tmp_path, "policy", {})
    saved = json.loads((tmp_path / "policy.json").read_text())
    saved["hyper"] = saved.pop("config")
    (tmp_path / "policy.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="policy.json was written by s2p-gym before 0.1.0"):
        load_algorithm(tmp_path)


def test_every_learner_of_the_registry_has_its_settings_group_and_algo_choice():
    import typing

    from s2p_gym.offline.algorithms import ALGORITHMS, Algo

    assert set(typing.get_args(Algo)) == set(ALGORITHMS) == {"bc", "iql", "cql"}
    for name, learner in ALGORITHMS.items():
        config = OfflineTrainConfig(algo=name)
        assert learner.name == name and type(config.learner()) is learner.config_class
    with pytest.raises(ValueError, match="choose bc, iql, cql"):
        OfflineTrainConfig(algo="sac")


def test_learner_rejects_a_config_of_another_learner():
    with pytest.raises(TypeError, match="IQLConfig"):
        make_algorithm("iql", (9, SIZE, SIZE), 2, BCConfig(**TINY))


def test_learner_rejects_a_batch_of_the_wrong_shape():
    learner = make_algorithm("bc", (3, SIZE, SIZE), 2, BCConfig(**TINY))
    with pytest.raises(ValueError, match="frame_stack or image size"):
        learner.update(tiny_data().sample(4, np.random.default_rng(0), 3))


# -- evaluation ----------------------------------------------------------------------------


class CountingEnv:
    """Frames whose value is the step number; reward 1 per step; truncates after 5."""

    def __init__(self) -> None:
        self.t = 0

    def _frame(self):
        return np.full((SIZE, SIZE, 3), self.t, np.uint8)

    def reset(self, seed=None):
        self.t = 0
        return {"pixels": self._frame()}, {}

    def step(self, action):
        self.t += 1
        return {"pixels": self._frame()}, 1.0, False, self.t >= 5, {}


def test_evaluation_scores_and_stacks_like_the_loader():
    seen = []

    def policy(stack):
        seen.append(stack.copy())
        return np.zeros(2, np.float32)

    result = evaluate_policy(policy, "reacher-easy", episodes=2, env=CountingEnv())
    assert result["returns"] == [5.0, 5.0] and result["return_std"] == 0.0
    assert result["normalized_score"] == pytest.approx(100 * (5 - 2.1) / (906 - 2.1))
    assert result["normalized_score"] == pytest.approx(normalized_score("reacher-easy", 5.0))
    # The loader's stacks of one 5-step episode with frame t == t.
    frames = np.arange(6, dtype=np.uint8)[:, None, None, None] * np.ones((1, 3, SIZE, SIZE))
    data = OfflineData(
        frames_chw=frames.astype(np.uint8),
        states=np.zeros((6, 1), np.float32),
        episode_start=np.zeros(6, np.int64),
        obs_index=np.arange(5),
        actions=np.zeros((5, 2), np.float32),
        rewards=np.ones(5, np.float32),
        terminals=np.zeros(5, bool),
        timeouts=np.eye(5, dtype=bool)[-1],
    )
    expected = data.stack_frames(np.arange(5), 3)
    np.testing.assert_array_equal(np.stack(seen[:5]), expected)


def test_frame_stacker_needs_a_reset():
    stacker = FrameStacker(3)
    with pytest.raises(RuntimeError):
        stacker.step(np.zeros((4, 4, 3), np.uint8))


def test_evaluation_on_the_real_env_runs():
    learner = make_algorithm("iql", (9, SIZE, SIZE), 1, IQLConfig(**TINY))
    result = evaluate_policy(
        learner, "cartpole-swingup", episodes=1, image_size=SIZE, max_episode_steps=3
    )
    assert result["lengths"] == [3] and np.isfinite(result["return_mean"])
    spec = get_task("cartpole-swingup")
    assert result["normalized_score"] == pytest.approx(
        normalized_score(spec, result["return_mean"])
    )


# -- training loop ---------------------------------------------------------------------------


def tiny_config(**overrides) -> OfflineTrainConfig:
    base = {"algo": "iql", "steps": 6, "batch_size": 16, "eval_every": 3, "log_every": 2}
    return OfflineTrainConfig(**{**base, "iql": IQLConfig(**TINY), **overrides})


def tiny_run(path, resume: bool = False) -> RunConfig:
    return RunConfig(out=str(path), resume=resume, device="cpu")


def tiny_train(config: OfflineTrainConfig, out, resume: bool = False) -> dict:
    """Trains on :func:`tiny_data` with the fixed evaluator, task reacher-easy, seed 0."""
    return train(config, tiny_data(), tiny_run(out, resume), "reacher-easy", 0, fake_evaluator)


@pytest.mark.parametrize("bad", [{"checkpoint_every": 0}, {"eval_episodes": 0}, {"steps": 0}])
def test_train_config_refuses_a_zero_interval(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        tiny_config(**bad)


def test_train_writes_logs_and_resumes_exactly(tmp_path):
    straight = tiny_train(tiny_config(), tmp_path / "a")
    assert straight["steps"] == 6
    rows = read_eval_log(tmp_path / "a" / "eval.csv")
    assert [row["step"] for row in rows] == [3, 6]
    assert straight["final_normalized_score"] == pytest.approx(
        normalized_score("reacher-easy", 2.1 + 9.039 * 6)
    )
    for name in ("curve.png", "summary.json", "config.json", "train.csv", "policy.safetensors"):
        assert (tmp_path / "a" / name).is_file()
    assert [p.name for p in (tmp_path / "a" / "checkpoints").iterdir()] == ["step_000000006"]
    with pytest.raises(FileExistsError, match="--resume"):
        tiny_train(tiny_config(), tmp_path / "a")

    tiny_train(tiny_config(steps=3), tmp_path / "b")
    resumed = tiny_train(tiny_config(), tmp_path / "b", resume=True)
    assert [row["step"] for row in resumed["evaluations"]] == [3, 6]
    assert_same_policy(tmp_path / "a", tmp_path / "b", atol=0)


def assert_same_policy(a, b, atol: float) -> None:
    first, second = load_algorithm(a), load_algorithm(b)
    assert first.config == second.config
    second_tensors = second.tensors(optimizers=False)[0]
    for key, value in first.tensors(optimizers=False)[0].items():
        torch.testing.assert_close(second_tensors[key], value, rtol=0, atol=atol)


# -- experiment runner -------------------------------------------------------------------------


def tiny_experiment(out, **overrides) -> ExperimentConfig:
    train_config = OfflineTrainConfig(steps=3, batch_size=8, eval_every=3, iql=IQLConfig(hidden=16))
    return ExperimentConfig(
        **{
            "dataset": "s2p/reacher-easy-random",
            "variants": ("real", "real+s2p"),
            "seeds": 2,
            "train": train_config,
            "run": RunConfig(out=str(out), device="cpu"),
            **overrides,
        }
    )


def test_experiment_runs_variants_seeds_and_resumes(tmp_path):
    calls = []

    def make_source(variant, config):
        calls.append(variant)
        return tiny_data(seed=len(calls))

    config = tiny_experiment(tmp_path / "exp")
    results = run_experiment(config, make_source, fake_evaluator)
    assert calls == ["real", "real", "real+s2p", "real+s2p"]
    out = tmp_path / "exp"
    for variant in ("real", "real+s2p"):
        for seed in (0, 1):
            run = out / variant / f"seed{seed}"
            assert (run / "summary.json").is_file()
            assert json.loads((run / "config.json").read_text())["metadata"]["variant"] == variant
    entry = results["variants"]["real"]
    assert entry["paper"] == PAPER_TABLE1[("reacher-easy-random", "iql")]["real"] == 33.75
    assert entry["mean"] == pytest.approx(normalized_score("reacher-easy", 2.1 + 9.039 * 3))
    markdown = (out / "results.md").read_text()
    assert "| real+s2p |" in markdown and "70.45" in markdown and "33.75" in markdown
    assert (out / "curves.png").is_file() and (out / "results.json").is_file()

    with pytest.raises(FileExistsError, match="--resume"):
        run_experiment(config, make_source, fake_evaluator)
    mtimes = {p: p.stat().st_mtime_ns for p in out.glob("*/seed*/summary.json")}
    resumed = dataclasses.replace(config, run=dataclasses.replace(config.run, resume=True))
    run_experiment(resumed, make_source, fake_evaluator)
    assert len(calls) == 4  # nothing retrained
    assert {p: p.stat().st_mtime_ns for p in out.glob("*/seed*/summary.json")} == mtimes
    other = dataclasses.replace(resumed, train=dataclasses.replace(config.train, algo="cql"))
    with pytest.raises(ValueError, match="choose another --out"):
        run_experiment(other, make_source, fake_evaluator)

    # A sweep cut short: the finished runs report alone, nothing trains.
    (out / "real+s2p" / "seed1" / "summary.json").unlink()
    partial = run_experiment(dataclasses.replace(config, report_only=True), make_source)
    assert len(calls) == 4
    assert partial["variants"]["real"]["finished"] == 2
    assert [run["seed"] for run in partial["variants"]["real+s2p"]["runs"]] == [0]
    assert "| real+s2p | " in (out / "results.md").read_text()
    with pytest.raises(FileNotFoundError, match="no experiment"):
        run_experiment(tiny_experiment(tmp_path / "none", report_only=True))


def test_experiment_resume_continues_a_run_stopped_by_max_minutes(tmp_path, monkeypatch):
    import s2p_gym.training.run as run_module

    clock = iter(range(0, 10_000_000, 30))  # every reading half a minute after the last

    class Clock:
        @staticmethod
        def perf_counter() -> float:
            return float(next(clock))

    calls = []

    def make_source(variant, config):
        calls.append(variant)
        return tiny_data()

    config = tiny_experiment(tmp_path / "exp", variants=("real",), seeds=1)
    stopped = dataclasses.replace(config, run=dataclasses.replace(config.run, max_minutes=1.0))
    with monkeypatch.context() as patch:
        patch.setattr(run_module, "time", Clock)
        stopped_results = run_experiment(stopped, make_source, fake_evaluator)
    summary = tmp_path / "exp" / "real" / "seed0" / "summary.json"
    assert json.loads(summary.read_text())["steps"] < config.train.steps
    assert stopped_results["variants"] == {}, "a stopped run is not a finished one"
    resumed = dataclasses.replace(config, run=dataclasses.replace(config.run, resume=True))
    results = run_experiment(resumed, make_source, fake_evaluator)
    assert len(calls) == 2, "the stopped run trains on"
    assert json.loads(summary.read_text())["steps"] == config.train.steps
    assert results["variants"]["real"]["runs"][0]["steps"] == config.train.steps


def test_experiment_resume_refuses_other_settings_naming_them(tmp_path):
    config = tiny_experiment(tmp_path / "exp", variants=("real",), seeds=1)
    run_experiment(config, lambda variant, config: tiny_data(), fake_evaluator)
    resume = dataclasses.replace(config.run, resume=True)
    other = dataclasses.replace(
        config, ratio=0.25, train=dataclasses.replace(config.train, steps=6), run=resume
    )
    with pytest.raises(ValueError, match=r"ratio: saved 0.5, asked 0.25.*train.steps"):
        run_experiment(other, lambda variant, config: tiny_data(), fake_evaluator)
    record = json.loads((tmp_path / "exp" / "experiment.json").read_text())
    assert record["ratio"] == 0.5 and record["train"]["steps"] == 3
    # How it runs may change: threads, device, workers.
    same = dataclasses.replace(config, run=dataclasses.replace(resume, threads=2))
    run_experiment(same, lambda variant, config: tiny_data(), fake_evaluator)
    # It may grow: a variant with the dataset only it reads, and a seed; the record keeps all.
    grown = dataclasses.replace(
        same, variants=("real+s2p",), seeds=2, synthetic_dataset="s2p/reacher-easy-random-x"
    )
    results = run_experiment(grown, lambda variant, config: tiny_data(), fake_evaluator)
    assert results["variants"]["real+s2p"]["finished"] == 2
    record = json.loads((tmp_path / "exp" / "experiment.json").read_text())
    assert record["variants"] == ["real", "real+s2p"] and record["seeds"] == 2
    assert (tmp_path / "exp" / "real" / "seed0" / "summary.json").is_file()
    # A resume asking for fewer variants and seeds reports every finished run all the same.
    # A resume asking for fewer variants need not repeat their datasets: it keeps the record's.
    results = run_experiment(same, lambda variant, config: tiny_data(), fake_evaluator)
    assert results["variants"]["real+s2p"]["finished"] == 2
    assert results["variants"]["real"]["finished"] == 1
    saved = json.loads((tmp_path / "exp" / "results.json").read_text())
    assert saved["variants"]["real+s2p"]["finished"] == 2
    assert saved["config"]["synthetic_dataset"] == "s2p/reacher-easy-random-x"
    report = dataclasses.replace(config, report_only=True)  # asks for real alone, reports all
    assert run_experiment(report)["variants"]["real+s2p"]["finished"] == 2


def test_experiment_resume_refuses_data_rebuilt_from_other_models(tmp_path):
    """The record names each dataset by what made it (models by weight hash, not folder): a
    seed added later on data rebuilt from another ensemble under the same id is refused."""
    imagined = tmp_path / "oracle"

    def write_card(dynamics_sha256: str, dynamics_folder: str) -> None:
        card = {
            "kind": "s2p",
            "dataset_id": "s2p/reacher-easy-random-oracle-v0",
            "source_dataset": "s2p/reacher-easy-random-v0",
            "synthetic_transitions": 10,
            "build_seconds": len(dynamics_folder),  # timings are not part of the identity
            "config": {
                "seed": 0,
                "workers": 1,
                "parallel": {"executor": "local"},
                "dynamics": dynamics_folder,
            },
            "models": {"dynamics_sha256": dynamics_sha256},
        }
        write_json(imagined / "card.json", card)

    write_card("aaa", "runs/dynamics")
    config = tiny_experiment(
        tmp_path / "exp",
        variants=("real", "real+oracle"),
        seeds=1,
        oracle_dataset=str(imagined),
    )
    run_experiment(config, lambda variant, config: tiny_data(), fake_evaluator)
    record = json.loads((tmp_path / "exp" / "experiment.json").read_text())
    assert record["data"]["oracle_dataset"]["models"] == {"dynamics_sha256": "aaa"}
    resume = dataclasses.replace(config.run, resume=True)
    write_card("aaa", "elsewhere/dynamics")  # the same weights read from another folder
    grown = dataclasses.replace(config, seeds=2, run=resume)
    assert (
        run_experiment(grown, lambda v, c: tiny_data(), fake_evaluator)["variants"]["real+oracle"][
            "finished"
        ]
        == 2
    )
    write_card("bbb", "runs/dynamics")  # retrained under the same folder
    with pytest.raises(ValueError, match=r"data\.oracle_dataset\.models\.dynamics_sha256"):
        run_experiment(
            dataclasses.replace(grown, seeds=3), lambda v, c: tiny_data(), fake_evaluator
        )


def test_experiment_flags_set_every_learner_setting(tmp_path):
    """Each field of each learner's config is a ``--<algo>.<field>`` flag of the command."""
    import tyro

    args = ["s2p/cheetah-run-mixed", "--algo", "cql", "--variants", "real", "s2p"]
    args += ["--out", str(tmp_path), "--resume", "--threads", "2", "--steps", "7"]
    expected = {}
    for algo, config_class in CONFIGS.items():
        values = {}
        for config_field in dataclasses.fields(config_class):
            flag = f"--{algo}.{config_field.name.replace('_', '-')}"
            default = config_field.default
            if isinstance(default, bool):
                values[config_field.name] = not default
                args.append(flag if not default else f"--{algo}.no-{flag[len(algo) + 3 :]}")
            else:
                values[config_field.name] = default * 2
                args += [flag, str(default * 2)]
        expected[algo] = config_class(**values)
    config = tyro.cli(ExperimentConfig, args=args)
    assert (config.train.bc, config.train.iql, config.train.cql) == tuple(expected.values())
    assert config.train.learner() == expected["cql"] and config.train.steps == 7
    assert config.variants == ("real", "s2p") and config.dataset == "s2p/cheetah-run-mixed"
    assert config.run == RunConfig(out=str(tmp_path), resume=True, threads=2)


def test_default_batch_sources_mix_and_cache(monkeypatch):
    from s2p_gym.offline import experiment

    loads = []

    def fake_load(dataset, progress=True, with_frames=True):
        loads.append(dataset)
        data = tiny_data(seed=len(loads))
        if dataset.endswith("-s2p"):
            data.synthetic = np.arange(len(data)) % 2 == 1  # every other one imagined
        return data

    monkeypatch.setattr(experiment, "load_dataset_source", fake_load)
    config = ExperimentConfig(dataset="s2p/reacher-easy-random", ratio=0.5)
    sources = experiment.DatasetBatchSources(progress=False)
    assert sources("real", config) is sources("real", config)  # loaded once
    mixed = sources("real+s2p", config)
    batch = mixed.sample(64, np.random.default_rng(0), 3)
    assert batch["pixels"].shape == (64, 9, SIZE, SIZE) and 0 < batch["synthetic"].sum() < 64
    assert loads == ["s2p/reacher-easy-random", "s2p/reacher-easy-random-s2p"]
    only = sources("s2p", config).sample(16, np.random.default_rng(0), 3)
    assert only["synthetic"].all()
    assert loads == ["s2p/reacher-easy-random", "s2p/reacher-easy-random-s2p"]
    with pytest.raises(ValueError, match="--real100k-dataset"):
        sources("real100k", config)


def test_the_imagined_states_variant_mixes_the_states_only_augmentation(monkeypatch):
    from s2p_gym.offline import experiment

    loads = []

    def fake_load(dataset, progress=True, with_frames=True):
        assert not with_frames  # learners on states never read frames
        loads.append(dataset)
        data = tiny_data(seed=len(loads))
        if dataset.endswith("-s2p"):
            data.synthetic = np.ones(len(data), bool)
        return data

    monkeypatch.setattr(experiment, "load_dataset_source", fake_load)
    with pytest.raises(ValueError, match="--observation state"):
        ExperimentConfig(dataset="s2p/reacher-easy-random-states", variants=("real+imagined",))
    config = ExperimentConfig(
        dataset="s2p/reacher-easy-random-states", variants=("real+imagined",), observation="state"
    )
    assert config.imagined_id() == "s2p/reacher-easy-random-states-s2p"
    mixed = experiment.DatasetBatchSources(progress=False, observation="state")(
        "real+imagined", config
    )
    batch = mixed.sample(64, np.random.default_rng(0))
    assert batch["latent"].shape == (64, tiny_data().states.shape[1])  # states, no frames
    assert batch["synthetic"].sum() == 32  # f = 0.5 of 64
    assert loads == ["s2p/reacher-easy-random-states", "s2p/reacher-easy-random-states-s2p"]
    assert "states-s2p (f = 0.5)" in config.data_description("real+imagined")

    def missing(dataset, progress=True, with_frames=True):
        if dataset.endswith("-s2p"):
            raise FileNotFoundError(dataset)
        return tiny_data()

    monkeypatch.setattr(experiment, "load_dataset_source", missing)
    with pytest.raises(FileNotFoundError, match="augment --dataset .* --states-only"):
        experiment.DatasetBatchSources(progress=False, observation="state")("real+imagined", config)


def test_an_experiment_encodes_latent_features_on_its_runs_device(tmp_path, monkeypatch):
    from s2p_gym.offline import experiment, latent_features

    encoded_on = []

    def fake_features(model_dir, dataset_id, cache=None, device="auto"):
        encoded_on.append(device)
        frames = len(tiny_data().episode_start)
        return latent_features.LatentFeatures(np.zeros((frames, 4), np.float32), None)

    monkeypatch.setattr(experiment, "load_dataset_source", lambda *args, **kwargs: tiny_data())
    monkeypatch.setattr(experiment, "cached_features", fake_features)
    config = ExperimentConfig(dataset="s2p/reacher-easy-random", latent_model="m")
    experiment.DatasetBatchSources(False, "m", device="cuda:1")("real", config)
    assert encoded_on == ["cuda:1"]


def test_an_experiment_on_states_trains_and_scores_on_the_state_vectors(tmp_path, tiny_cartpole):
    train_config = OfflineTrainConfig(steps=4, eval_every=4, eval_episodes=1, log_every=2)
    train_config.iql.hidden = 8
    config = ExperimentConfig(
        dataset="s2p/cartpole-swingup-random",
        observation="state",
        variants=("real",),
        seeds=1,
        train=train_config,
        run=RunConfig(out=str(tmp_path / "exp"), threads=1),
    )
    results = run_experiment(config)
    assert results["observation"] == "state"
    summary = json.loads((tmp_path / "exp/real/seed0/summary.json").read_text())
    assert summary["obs_shape"] == [5] and summary["metadata"]["observation"] == "state"
    assert np.isfinite(results["variants"]["real"]["mean"])
    assert "state vectors" in (tmp_path / "exp/results.md").read_text()
    with pytest.raises(ValueError, match="drop --latent-model"):
        dataclasses.replace(config, latent_model="runs/latent")


def test_experiment_config_ids_and_errors():
    config = ExperimentConfig(dataset="s2p/walker-walk-expert-v0")
    assert parse_dataset("s2p/walker-walk-expert-v0") == ("walker-walk", "expert")
    assert parse_dataset("runs/d100k/s2p/cheetah-run-mixed-v0") == ("cheetah-run", "mixed")
    assert parse_dataset("s2p/reacher-easy-random-states-v0") == ("reacher-easy", "random")
    assert config.synthetic_id() == "s2p/walker-walk-expert-s2p"
    assert config.task == "walker-walk"
    assert config.out_dir() == Path("runs/offline/walker-walk-expert-iql")
    assert config.run_config("real", 2).out == "runs/offline/walker-walk-expert-iql/real/seed2"
    with pytest.raises(ValueError, match="--steps 100000"):
        config.real100k_id()
    with pytest.raises(ValueError, match="distinct variants"):
        ExperimentConfig(dataset="s2p/walker-walk-expert", variants=("real", "real"))
    with pytest.raises(ValueError, match="seeds"):
        ExperimentConfig(dataset="s2p/walker-walk-expert", seeds=0)
    # Every dataset that only some variants read may be set when an experiment grows.
    fields = {field.name for field in dataclasses.fields(ExperimentConfig)}
    assert set(VARIANT_DATASETS) == {name for name in fields if name.endswith("_dataset")}


# -- exports -------------------------------------------------------------------------------------


def test_npz_round_trip_and_alignment(tmp_path):
    data = tiny_data(terminal_last=True)
    path = to_npz(data, tmp_path / "data.npz")
    arrays = load_npz(path)
    assert len(arrays["obs"]) == len(data) == 24 and arrays["obs"].shape == (24, 9, SIZE, SIZE)
    assert int(arrays["timeout"].sum()) == 1 and int(arrays["terminal"].sum()) == 1
    same_episode = arrays["episode"][:-1] == arrays["episode"][1:]
    # next_obs[i] is obs[i + 1] within an episode: the newest frame, and the whole stack.
    np.testing.assert_array_equal(
        arrays["next_obs"][:-1][same_episode][:, -3:], arrays["obs"][1:][same_episode][:, -3:]
    )
    np.testing.assert_array_equal(
        arrays["next_obs"][:-1][same_episode], arrays["obs"][1:][same_episode]
    )
    np.testing.assert_array_equal(arrays["action"], data.actions)
    with pytest.raises(FileExistsError):
        to_npz(data, path)
    data.synthetic = np.zeros(len(data), bool)
    assert export_arrays(data)["synthetic"].shape == (len(data),)
    sampled = export_arrays(data, num_samples=10, seed=1)
    assert len(sampled["reward"]) == 10 and (sampled["episode"] == -1).all()


def test_d3rlpy_arrays_keep_every_transition():
    data = tiny_data(terminal_last=True)  # episode 0 times out, episode 1 terminates
    arrays = d3rlpy_arrays(data)
    assert len(arrays["observations"]) == len(data) + 1  # one final observation appended
    assert arrays["timeouts"].sum() == 1 and arrays["terminals"].sum() == 1
    stacks = data.batch(np.arange(len(data)))
    real = np.flatnonzero(~arrays["is_padding"])
    np.testing.assert_array_equal(arrays["observations"][real], stacks["pixels"])
    # A non-terminal row's next observation is the next row, the appended one included.
    last_of_first = 11
    np.testing.assert_array_equal(
        arrays["observations"][last_of_first + 1], stacks["next_pixels"][last_of_first]
    )


def test_to_d3rlpy_builds_a_dataset():
    pytest.importorskip("d3rlpy")
    dataset = to_d3rlpy(tiny_data())
    assert dataset.transition_count == 24


# -- plots ---------------------------------------------------------------------------------------


def test_line_plot_writes_a_png_of_the_size(tmp_path):
    from PIL import Image

    x = [0, 1000, 2000, 3000]
    series = [
        Series("real", x, [1.0, 5.0, 8.0, 9.0], std=[0.5, 1.0, 1.0, 0.5], reference=10.0),
        Series("real+s2p", x, [None, 6.0, float("nan"), 12.0]),
    ]
    path = line_plot(tmp_path / "p.png", series, "title", "steps", "score", size=(400, 300))
    with Image.open(path) as image:
        assert image.format == "PNG" and image.size == (400, 300)
    assert nice_ticks(0, 97)[-1] >= 97 and nice_ticks(3, 3)


def test_line_plot_marks_the_points_of_sparse_series_only(tmp_path):
    import numpy as np
    from PIL import Image

    from s2p_gym.plot import MAX_MARKED_POINTS

    def coloured_pixels(points: int) -> int:
        """Pixels of the first series' colour: its line, its legend entry and any dots."""
        x = np.linspace(0.0, 1.0, points).tolist()
        series = [Series("flat", x, [1.0] * points), Series("axis", [0.0, 1.0], [0.0, 2.0])]
        path = line_plot(tmp_path / f"{points}.png", series, size=(400, 300))
        with Image.open(path) as image:
            pixels = np.asarray(image.convert("RGB")).astype(int)
        return int((np.abs(pixels - np.array(PALETTE[0])).sum(axis=-1) < 60).sum())

    # The same flat line; only the sparse one carries a dot on each of its points.
    assert coloured_pixels(MAX_MARKED_POINTS + 1) < 0.8 * coloured_pixels(MAX_MARKED_POINTS)


@pytest.mark.parametrize("algo", ["bc", "iql", "cql"])
def test_learners_train_and_act_on_latent_features(algo, tmp_path):

    torch.manual_seed(0)
    configs = {"bc": BCConfig, "iql": IQLConfig, "cql": CQLConfig}
    learner = make_algorithm(algo, (12,), 2, configs[algo](hidden=16))
    assert learner.on_latents and learner.feature_size == 12
    assert not list(learner.networks["encoder"].parameters())  # the latent is the feature
    rng = np.random.default_rng(0)
    batch = {
        "latent": rng.normal(size=(8, 12)).astype(np.float32),
        "next_latent": rng.normal(size=(8, 12)).astype(np.float32),
        "action": rng.uniform(-1, 1, (8, 2)).astype(np.float32),
        "reward": rng.normal(size=8).astype(np.float32),
        "terminal": np.zeros(8, bool),
    }
    losses = learner.update(batch)
    assert all(np.isfinite(value) for value in losses.values())
    assert learner.act(batch["latent"][0]).shape == (2,)
    assert learner.act(batch["latent"]).shape == (8, 2)
    with pytest.raises(ValueError, match="latent observations"):
        learner.update(
            {**{k: v for k, v in batch.items() if k != "latent"}, "pixels": batch["latent"]}
        )
    learner.fit_standardizer(batch["latent"] * 5.0 + 3.0)
    learner.save(tmp_path)
    loaded = load_algorithm(tmp_path)
    np.testing.assert_allclose(loaded.act(batch["next_latent"]), learner.act(batch["next_latent"]))
    # the statistics travel with the policy file
    np.testing.assert_allclose(
        loaded.networks["encoder"].mean.numpy(), (batch["latent"] * 5.0 + 3.0).mean(0), rtol=1e-5
    )


def test_vector_learners_standardise_with_the_training_datas_statistics():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    observations = rng.normal([0.0, 10.0, -3.0], [0.1, 3.0, 1.0], size=(4000, 3))
    learner = make_algorithm("iql", (3,), 1, IQLConfig(hidden=8))
    learner.fit_standardizer(observations)
    standardised = learner.networks["encoder"](torch.as_tensor(observations, dtype=torch.float32))
    np.testing.assert_allclose(standardised.mean(0).numpy(), 0.0, atol=1e-4)
    np.testing.assert_allclose(standardised.std(0).numpy(), 1.0, atol=0.02)
    with pytest.raises(ValueError, match=r"\(N >= 2, 3\)"):
        learner.fit_standardizer(observations[:, :2])
    plain = make_algorithm("iql", (3,), 1, IQLConfig(hidden=8, standardize=False))
    plain.fit_standardizer(observations)  # off: the observations reach the MLPs as they are
    assert isinstance(plain.networks["encoder"], torch.nn.Identity)


def test_eta_is_an_offline_policy_on_the_datasets_states_that_augment_takes(
    tmp_path, tiny_cartpole
):
    from s2p_gym.augment import rollout_policy
    from s2p_gym.cli import main

    out = tmp_path / "eta"
    args = ["train", "eta", "--dataset", "s2p/cartpole-swingup-random", "--out", str(out)]
    args += ["--steps", "6", "--eval-every", "6", "--eval-episodes", "1", "--iql.hidden", "8"]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["obs_shape"] == [5] and np.isfinite(summary["final_return_mean"])
    # train() fitted the standardisation on the dataset's states
    learner = load_algorithm(out)
    states = load_offline_data("s2p/cartpole-swingup-random", progress=False).states
    np.testing.assert_allclose(
        learner.networks["encoder"].mean.numpy(), states.mean(0), atol=0.1 * states.std(0).max()
    )
    policy = rollout_policy(str(out), 1)
    actions = policy(np.zeros((4, 5), np.float32), np.random.default_rng(0))
    assert actions.shape == (4, 1) and np.all(np.abs(actions) <= 1)
    with pytest.raises(FileNotFoundError, match="train eta"):
        rollout_policy(str(tmp_path / "nothing"), 1)
