"""The executors of the embarrassingly parallel commands: local processes against Ray."""

import dataclasses
import json
import os

import minari
import numpy as np
import pytest
from tiny_models import tiny_dynamics, tiny_generator

from s2p_gym.augment import AugmentConfig, augment
from s2p_gym.config import ComputeConfig
from s2p_gym.data.build import BuildConfig, build_dataset
from s2p_gym.executors import ExecutorConfig, ordered_map


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance of 2 CPUs for the module's tests, shut down after them."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ExecutorConfig(executor="ray")
    ray.shutdown()


def test_jobs_come_back_in_order(local_ray):
    # Functions travel by reference: the workers import them (a builtin here; the build test
    # below runs the package's own, after each actor's initializer made its env).
    for executor in (ExecutorConfig(), local_ray):
        assert list(ordered_map(str, range(9), 2, executor)) == [str(job) for job in range(9)]


def test_a_build_through_ray_gives_the_local_builds_bytes(tmp_path, monkeypatch, local_ray):
    # Against one local worker (test_datasets checks a local pool against it).
    episodes = {}
    for name, executor, workers in (("local", ExecutorConfig(), 1), ("ray", local_ray, 2)):
        monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / name))
        config = BuildConfig(name="cartpole-swingup-random", steps=250, image_size=16)
        config = dataclasses.replace(config, workers=workers, parallel=executor)
        card = build_dataset(config)
        assert card["config"]["parallel"]["executor"] == name
        episodes[name] = list(minari.load_dataset("s2p/cartpole-swingup-random").iterate_episodes())
    assert len(episodes["ray"]) == len(episodes["local"]) == 2
    for episode, reference in zip(episodes["ray"], episodes["local"], strict=True):
        pixels, expected = episode.observations["pixels"], reference.observations["pixels"]
        assert pixels.tobytes() == expected.tobytes()
        np.testing.assert_array_equal(episode.actions, reference.actions)
        np.testing.assert_array_equal(episode.infos["physics"], reference.infos["physics"])


def test_split_augmentation_gives_the_same_bytes_on_any_workers_and_executor(
    tmp_path, monkeypatch, local_ray
):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    build_dataset(BuildConfig(name="reacher-easy-random", steps=20, image_size=16))
    tiny_dynamics(6, 2, members=3).save(tmp_path / "dynamics")
    tiny_generator(6, 16).save(tmp_path / "generator")
    base = {"generator": str(tmp_path / "generator"), "dynamics": str(tmp_path / "dynamics")}
    base.update(dataset="s2p/reacher-easy-random", transitions=10, batch_size=3)
    base.update(compute=ComputeConfig(threads=1))
    episodes = {}
    for name, workers, executor in (
        ("one", 1, ExecutorConfig()),
        ("local", 2, ExecutorConfig()),
        ("ray", 1, local_ray),  # one actor runs every batch: split work all the same
    ):
        card = augment(
            AugmentConfig(**base, name=f"s2p/{name}", workers=workers, parallel=executor)
        )
        assert card["rollouts"] == 10
        episodes[name] = list(minari.load_dataset(f"s2p/{name}-v0").iterate_episodes())
    # Split work: the same bytes whoever ran which batch.
    for episode, reference in zip(episodes["ray"], episodes["local"], strict=True):
        assert episode.id == reference.id
        assert (
            episode.observations["pixels"].tobytes() == reference.observations["pixels"].tobytes()
        )
        np.testing.assert_array_equal(episode.actions, reference.actions)
        np.testing.assert_array_equal(
            episode.infos["source_frame"], reference.infos["source_frame"]
        )
    # One process keeps its single stream, the bytes of datasets augmented before splitting.
    starts = {name: [int(e.infos["source_frame"][0]) for e in episodes[name]] for name in episodes}
    assert starts["one"] != starts["local"]
    with pytest.raises(ValueError, match="one process"):
        augment(AugmentConfig(**base, name="s2p/zero-shot", workers=2), policy=lambda s, rng: s)


def test_bad_executor_settings_name_the_fix():
    with pytest.raises(ValueError, match="executor must be one of"):
        ExecutorConfig(executor="dask")
    with pytest.raises(ValueError, match="--executor ray"):
        ExecutorConfig(ray_address="auto")
    with pytest.raises(ValueError, match="workers must be >= 1"):
        list(ordered_map(str, [1], 0))


def test_an_experiment_sweep_gives_the_same_runs_through_ray(tmp_path, tiny_cartpole, local_ray):
    from s2p_gym.cli import main

    # On states: the workers' batch sources and evaluators are what goes through Ray; the
    # latent model's encoding is tested in a process of its own (tests/test_latent.py).
    args = ["experiment", "s2p/cartpole-swingup-random", "--observation", "state"]
    args += ["--variants", "real", "--seeds", "2", "--steps", "4", "--eval-every", "4"]
    args += ["--eval-episodes", "1", "--iql.hidden", "8"]
    finals = {}
    # (--workers 2 alone runs the same jobs on a local pool: the build above tests that path.)
    # One actor: the runs go through Ray all the same (the build test spreads jobs over two).
    for name, extra in (("sequential", []), ("ray", ["--workers", "1", "--executor", "ray"])):
        assert main([*args, "--out", str(tmp_path / name), *extra]) == 0
        results = json.loads((tmp_path / name / "results.json").read_text())
        runs = results["variants"]["real"]["runs"]
        finals[name] = [(run["seed"], run["final_return_mean"]) for run in runs]
    assert finals["ray"] == finals["sequential"]
    assert [seed for seed, _ in finals["sequential"]] == [0, 1]


def test_ray_actors_request_an_equal_share_of_the_gpus_where_the_work_is_cuda():
    from s2p_gym.executors import gpu_share

    assert gpu_share("cpu", 4, gpus=8) == 0  # Ray then shows the actor no GPU
    assert gpu_share("auto", 4, gpus=0) == 0  # auto runs on the CPU
    assert gpu_share("auto", 4, gpus=1) == gpu_share("cuda", 4, gpus=1) == 0.25
    assert gpu_share("cuda", 3, gpus=2) == 0.5  # two actors per GPU: all three fit
    assert gpu_share("cuda", 1, gpus=4) == 1
    with pytest.raises(ValueError, match="no GPU"):
        gpu_share("cuda", 2, gpus=0)
    with pytest.raises(ValueError, match="--device cuda"):
        gpu_share("cuda:1", 2, gpus=2)


def test_local_workers_take_the_gpus_in_turn(monkeypatch):
    from s2p_gym import executors
    from s2p_gym.executors import worker_gpu

    assert [worker_gpu(i, "auto", ["2", "5"]) for i in range(3)] == ["2", "5", "2"]
    assert worker_gpu(1, "cpu", ["0", "1"]) is None
    assert worker_gpu(0, "auto", []) is None
    assert worker_gpu(1, "cuda:0", ["0", "1"]) is None  # a numbered GPU, as asked
    monkeypatch.setattr(executors, "_visible_gpus", lambda device: ["7", "8"])
    seen = set(ordered_map(os.getenv, ["CUDA_VISIBLE_DEVICES"] * 4, 2, device="cuda"))
    assert seen and seen <= {"7", "8"}
