"""The synthetic env, the mixing sampler and S2P augmentation, on tiny untrained models."""

import dataclasses

import gymnasium as gym
import minari
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tiny_models import tiny_dynamics, tiny_generator, tiny_offline_data

from s2p_gym.augment import AugmentConfig, augment, augmented_dataset_name
from s2p_gym.data.build import BuildConfig, build_dataset
from s2p_gym.data.loader import OfflineData, load_offline_data
from s2p_gym.data.mixing import MixedSampler, to_tensors
from s2p_gym.envs.synthetic_env import Imagination, SyntheticEnv, SyntheticVectorEnv
from s2p_gym.models.dynamics import DynamicsEnsemble
from s2p_gym.models.generator import S2PGenerator

TASK, STATE_DIM, ACTION_DIM, SIZE = "reacher-easy", 6, 2, 16


@pytest.fixture(autouse=True)
def _own_minari_root(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))


def tiny_models(seed: int = 0) -> tuple[DynamicsEnsemble, S2PGenerator]:
    generator = tiny_generator(STATE_DIM, SIZE, seed)
    return tiny_dynamics(STATE_DIM, ACTION_DIM, members=3), generator


def tiny_data(episodes: int = 3, steps: int = 10, seed: int = 0) -> OfflineData:
    return tiny_offline_data(STATE_DIM, ACTION_DIM, SIZE, episodes, steps, seed)


@pytest.fixture
def imagination() -> Imagination:
    dynamics, generator = tiny_models()
    return Imagination(dynamics, generator, tiny_data(), task=TASK)


def test_synthetic_env_passes_check_env_and_matches_the_real_spaces(imagination):
    env = gym.make("S2P/Synthetic-v0", imagination=imagination).unwrapped
    assert isinstance(env, SyntheticEnv)
    check_env(env, skip_render_check=True)
    real = gym.make("S2P/ReacherEasy-v0", image_size=SIZE)
    assert env.observation_space == real.observation_space
    assert env.action_space == real.action_space
    real.close()


def test_synthetic_steps_are_seeded_and_penalised(imagination):
    def rollout(seed: int):
        env = SyntheticEnv(imagination=imagination, horizon=4)
        observation, info = env.reset(seed=seed)
        frames, rewards, infos = [observation["pixels"]], [], []
        for action in np.linspace(-1, 1, 4 * ACTION_DIM).reshape(4, ACTION_DIM):
            observation, reward, terminated, truncated, info = env.step(action)
            frames.append(observation["pixels"])
            rewards.append(reward)
            infos.append(info)
        assert truncated and not terminated  # horizon reached
        return np.stack(frames), np.array(rewards), infos

    frames, rewards, infos = rollout(3)
    again, rewards_again, _ = rollout(3)
    np.testing.assert_array_equal(frames, again)
    np.testing.assert_array_equal(rewards, rewards_again)
    other, _, _ = rollout(4)
    assert not np.array_equal(frames, other)
    penalty = imagination.penalty
    assert penalty == 2.0  # reacher-easy's lambda in the task table
    for reward, info in zip(rewards, infos, strict=True):
        assert reward == pytest.approx(info["raw_reward"] - penalty * info["uncertainty"], rel=1e-5)
        assert 0 <= info["member"] < 3 and info["uncertainty"] > 0


def test_synthetic_env_starts_from_dataset_frames_and_rejects_bad_actions(imagination):
    env = SyntheticEnv(imagination=imagination)
    observation, info = env.reset(seed=0, options={"start_frame": 5})
    np.testing.assert_array_equal(observation["pixels"], imagination.data.frames[5])
    np.testing.assert_array_equal(observation["state"], imagination.data.states[5])
    for bad in (np.zeros(3), np.array([np.nan, 0.0])):
        with pytest.raises(ValueError, match="(?i)action"):
            env.step(bad)
    threshold = SyntheticEnv(imagination=imagination, uncertainty_threshold=0.0)
    threshold.reset(seed=0)
    assert threshold.step(np.zeros(ACTION_DIM))[3]  # any uncertainty passes 0
    with pytest.raises(RuntimeError, match="reset"):
        threshold.step(np.zeros(ACTION_DIM))
    with pytest.raises(ValueError, match="task="):  # no models, no data: which task's zoo?
        SyntheticEnv()


def test_imagination_checks_its_inputs():
    dynamics, generator = tiny_models()
    data = tiny_data()
    with pytest.raises(ValueError, match="task="):
        Imagination(dynamics, generator, data)
    with pytest.raises(ValueError, match="uncertainty"):
        Imagination(dynamics, generator, data, task=TASK, uncertainty="biggest")
    with pytest.raises(ValueError, match="State sizes differ"):
        Imagination(dynamics, generator, data, task="cheetah-run")  # fine task, wrong data
    with pytest.raises(ValueError, match="resize"):
        Imagination(dynamics, generator, data.resized(32), task=TASK)
    with pytest.raises(ValueError, match="penalty"):
        Imagination(dynamics, generator, data, task=TASK, penalty=float("nan"))


def test_vector_env_steps_many_imagined_envs_with_next_step_autoreset(imagination):
    envs = gym.make_vec(
        "S2P/Synthetic-v0",
        num_envs=5,
        vectorization_mode="vector_entry_point",
        imagination=imagination,
        horizon=2,
    )
    assert isinstance(envs, SyntheticVectorEnv)
    observations, infos = envs.reset(seed=0)
    assert observations["pixels"].shape == (5, SIZE, SIZE, 3)
    assert observations["pixels"].dtype == np.uint8
    np.testing.assert_array_equal(
        observations["state"], imagination.data.states[infos["start_frame"]]
    )
    actions = np.zeros((5, ACTION_DIM))
    _, rewards, terminated, truncated, infos = envs.step(actions)
    assert not truncated.any() and not terminated.any() and infos["member"].shape == (5,)
    _, _, _, truncated, _ = envs.step(actions)
    assert truncated.all()
    observations, rewards, _, truncated, infos = envs.step(actions)  # the autoreset step
    np.testing.assert_array_equal(rewards, 0.0)
    assert not truncated.any() and infos["_start_frame"].all()
    np.testing.assert_array_equal(
        observations["pixels"], imagination.data.frames[infos["start_frame"]]
    )
    with pytest.raises(ValueError, match="shape"):
        envs.step(np.zeros((4, ACTION_DIM)))


def test_mixed_sampler_holds_its_ratio_over_many_batches():
    real, synthetic = tiny_data(seed=0), tiny_data(seed=1)
    synthetic.synthetic = np.zeros(len(synthetic), bool)
    synthetic.synthetic[[3, 7, 12]] = True
    sampler = MixedSampler(real, synthetic, real_fraction=0.3)
    rng = np.random.default_rng(0)
    shares = []
    for _ in range(300):
        batch = sampler.sample(25, rng)
        shares.append(1 - batch["synthetic"].mean())
        imagined = batch["synthetic"]
        # synthetic rows are imagined transitions of the synthetic data, real rows real ones
        for action in batch["action"][imagined]:
            assert any(np.array_equal(action, synthetic.actions[i]) for i in (3, 7, 12))
    assert np.mean(shares) == pytest.approx(0.3, abs=0.01)
    assert batch["pixels"].shape == (25, 9, SIZE, SIZE)
    tensors = to_tensors(batch)
    assert tensors["pixels"].dtype == torch.uint8 and tensors["reward"].dtype == torch.float32
    with pytest.raises(ValueError, match="real_fraction"):
        MixedSampler(real, synthetic, real_fraction=1.5)
    with pytest.raises(ValueError, match="frames differ"):
        MixedSampler(real, synthetic.resized(32))


def test_mixed_sampler_refuses_a_real_dataset_as_its_synthetic_source():
    real, other = tiny_data(seed=0), tiny_data(seed=1)
    with pytest.raises(ValueError, match="no synthetic flags.*mix two real datasets"):
        MixedSampler(real, other, 0.5)
    flagged = dataclasses.replace(other, synthetic=np.ones(len(other), bool))
    batch = MixedSampler(real, flagged, 0.5).sample(40, np.random.default_rng(0))
    assert 0 < batch["synthetic"].sum() < 40


def test_augment_writes_a_plain_minari_dataset_of_flagged_imagined_transitions(tmp_path):
    build_dataset(BuildConfig(name="reacher-easy-random", steps=20, image_size=SIZE))
    dynamics, generator = tiny_models()
    dynamics.save(tmp_path / "dynamics")
    generator.save(tmp_path / "generator")
    config = AugmentConfig(
        dataset="s2p/reacher-easy-random",
        generator=str(tmp_path / "generator"),
        dynamics=str(tmp_path / "dynamics"),
        horizon=2,
        transitions=12,
        batch_size=4,
    )
    card = augment(config)
    assert augmented_dataset_name(config.dataset) == "s2p/reacher-easy-random-s2p"
    assert card["dataset_id"] == "s2p/reacher-easy-random-s2p-v0"
    assert card["synthetic_transitions"] == 12 and card["rollouts"] == 6
    dataset = minari.load_dataset("s2p/reacher-easy-random-s2p-v0")  # plain Minari
    assert dataset.total_episodes == 6
    real = load_offline_data("s2p/reacher-easy-random", progress=False)
    data = load_offline_data(dataset, progress=False)
    assert data.synthetic.sum() == 12
    for episode in dataset.iterate_episodes():
        flags = episode.infos["synthetic"]
        context = int((~flags).sum())
        assert 1 <= context <= 3 and flags[context:].all() and len(flags) == context + 2
        source = int(episode.infos["source_frame"][0])
        # the last real frame is the start frame of the rollout, taken from the real data
        np.testing.assert_array_equal(
            episode.observations["pixels"][context - 1], real.frames[source]
        )
        penalised = episode.rewards[context - 1 :]
        raw = episode.infos["raw_reward"][context:]
        uncertainty = episode.infos["uncertainty"][context:]
        np.testing.assert_allclose(penalised, raw - 2.0 * uncertainty, rtol=1e-5)
    with pytest.raises(FileExistsError, match="--force"):
        augment(config)
    sampler = MixedSampler(real, data)
    assert sampler.sample(64, np.random.default_rng(0))["synthetic"].sum() > 0


def test_augmented_dataset_name_of_real_pixel_datasets_only():
    assert augmented_dataset_name("s2p/cheetah-run-mixed-v0") == "s2p/cheetah-run-mixed-s2p"
    for not_real_pixels in ("s2p/cheetah-run-mixed-s2p", "s2p/walker-run-mixed-states"):
        with pytest.raises(ValueError, match="--name"):
            augmented_dataset_name(not_real_pixels)


def test_the_generator_precision_auto_picks_what_the_hardware_runs_fast():
    from s2p_gym.devices import resolve_precision

    dynamics, generator = tiny_models()
    chosen = Imagination(dynamics, generator, tiny_data(), task=TASK, precision="auto")
    assert chosen.renderer.precision == resolve_precision("auto", torch.device("cpu"))
    with pytest.raises(ValueError, match="precision must be"):
        Imagination(dynamics, generator, tiny_data(), task=TASK, precision="fp16")


def test_the_oracle_draws_onto_the_imagination_s_device():
    from s2p_gym.envs.state_physics import OracleRenderer

    dynamics, _ = tiny_models()
    oracle = OracleRenderer(TASK, SIZE, device="meta")  # a device other than the imagination's
    imagination = Imagination(dynamics, oracle, tiny_data(), task=TASK, device="cpu")
    assert imagination.renderer.device == imagination.device == torch.device("cpu")
