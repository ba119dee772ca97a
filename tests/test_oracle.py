"""The oracle: imagined states rendered by MuJoCo instead of the generator."""

import dataclasses

import minari
import numpy as np
import pytest
import torch
from tiny_models import tiny_dynamics

from s2p_gym.augment import AugmentConfig, augment
from s2p_gym.data.loader import load_offline_data
from s2p_gym.envs.pixel_env import S2PPixelEnv
from s2p_gym.envs.state_physics import (
    ORACLE_TASKS,
    OracleDynamics,
    OracleRenderer,
    physics_from_state,
)
from s2p_gym.models.dynamics import UNCERTAINTY_TYPES
from s2p_gym.models.images import to_model_images


@pytest.mark.parametrize("task", ORACLE_TASKS)
def test_the_observed_state_gives_back_the_frame(task):
    env = S2PPixelEnv(task, image_size=24)
    env.action_space.seed(1)
    observation, _ = env.reset(seed=1)
    for _ in range(3):
        observation, *_ = env.step(env.action_space.sample())
    physics, scene = physics_from_state(env, observation["state"])
    np.testing.assert_array_equal(env.render_physics_state(physics, scene), observation["pixels"])
    state = env.state_from_physics(physics, scene)
    np.testing.assert_allclose(state, observation["state"], atol=1e-5)
    renderer = OracleRenderer(task, image_size=24)
    frames = renderer(torch.from_numpy(observation["state"][None]), torch.zeros(1, 3, 24, 24))
    torch.testing.assert_close(frames, to_model_images(observation["pixels"][None]))
    env.close()


def test_tasks_whose_state_hides_the_physics_have_no_oracle():
    with pytest.raises(ValueError, match="does not determine"):
        OracleRenderer("cheetah-run")


def test_an_oracle_augmentation_draws_the_imagined_states_true_frames(tmp_path, tiny_cartpole):
    tiny_dynamics(5, 1).save(tmp_path / "dynamics")
    config = AugmentConfig(
        dataset="s2p/cartpole-swingup-random",
        dynamics=str(tmp_path / "dynamics"),
        oracle=True,
        transitions=6,
        horizon=3,
    )
    with pytest.raises(ValueError, match="--name"):
        augment(config)
    config.name = "s2p/cartpole-swingup-random-oracle"
    augment(config)
    data = load_offline_data("s2p/cartpole-swingup-random-oracle-v0", progress=False)
    env = S2PPixelEnv("cartpole-swingup", image_size=16)
    imagined = np.flatnonzero(data.synthetic)
    assert len(imagined) == 6
    for frame in data.obs_index[imagined] + 1:
        drawn = env.render_physics_state(*physics_from_state(env, data.states[frame]))
        np.testing.assert_array_equal(drawn, data.frames[frame])
    card = minari.load_dataset("s2p/cartpole-swingup-random-oracle-v0").storage.metadata
    assert "oracle" in card["description"]


def test_the_oracle_variant_needs_its_dataset_and_mixes_it(monkeypatch):
    from s2p_gym.offline import experiment
    from s2p_gym.offline.experiment import DatasetBatchSources, ExperimentConfig

    config = ExperimentConfig("s2p/reacher-easy-random", variants=("real+oracle",))
    with pytest.raises(ValueError, match="augment --dataset s2p/reacher-easy-random --oracle"):
        experiment.run_experiment(config)
    loaded = []

    def fake_load(dataset, progress=True, with_frames=True):
        from tiny_models import tiny_offline_data

        loaded.append(dataset)
        data = tiny_offline_data(6, 2)
        if "oracle" in dataset:  # an augmentation's transitions carry the synthetic flag
            data = dataclasses.replace(data, synthetic=np.ones(len(data), bool))
        return data

    monkeypatch.setattr(experiment, "load_dataset_source", fake_load)
    config.oracle_dataset = "s2p/reacher-easy-random-oracle-v0"
    source = DatasetBatchSources(progress=False)("real+oracle", config)
    assert loaded == ["s2p/reacher-easy-random", "s2p/reacher-easy-random-oracle-v0"]
    assert source.real_fraction == config.ratio
    assert "oracle" in config.data_description("real+oracle")


@pytest.mark.parametrize("task", ORACLE_TASKS)
def test_oracle_dynamics_steps_an_observed_state_as_the_env_does(task):
    env = S2PPixelEnv(task, obs_type="state")
    env.action_space.seed(2)
    state, _ = env.reset(seed=2)
    states, actions, next_states, rewards = [], [], [], []
    for _ in range(4):
        action = env.action_space.sample()
        next_state, reward, *_ = env.step(action)
        states.append(state), actions.append(action)
        next_states.append(next_state), rewards.append(reward)
        state = next_state
    during = env.physics.get_state().copy()
    prediction = OracleDynamics(task).predict(np.stack(states), np.stack(actions))
    np.testing.assert_allclose(prediction.next_state, np.stack(next_states), atol=1e-4)
    np.testing.assert_allclose(prediction.reward, rewards, atol=1e-5)
    assert set(prediction.uncertainty) == set(UNCERTAINTY_TYPES)
    assert all(not values.any() for values in prediction.uncertainty.values())
    np.testing.assert_array_equal(prediction.member, -1)
    # stepping a stored state leaves the episode in progress as it was
    physics, scene = physics_from_state(env, states[0])
    env.step_from_physics_state(physics, actions[0], scene)
    np.testing.assert_array_equal(env.physics.get_state(), during)
    env.close()


def test_an_oracle_dynamics_augmentation_writes_true_transitions(tmp_path, tiny_cartpole):
    config = AugmentConfig(
        dataset="s2p/cartpole-swingup-random",
        oracle_dynamics=True,
        states_only=True,
        transitions=5,
    )
    with pytest.raises(ValueError, match="--name s2p/cartpole-swingup-random-states-oracle-dyn"):
        augment(config)
    with pytest.raises(ValueError, match="takes no --dynamics"):
        augment(dataclasses.replace(config, dynamics=str(tmp_path), name="s2p/x"))
    config.name = "s2p/cartpole-swingup-random-states-oracle-dynamics"
    card = augment(config)
    assert card["models"]["dynamics_sha256"] is None
    data = load_offline_data(f"{config.name}-v0", progress=False)
    imagined = np.flatnonzero(data.synthetic)
    assert len(imagined) == 5
    expected = OracleDynamics("cartpole-swingup").predict(
        data.states[data.obs_index[imagined]], data.actions[imagined]
    )
    np.testing.assert_allclose(data.states[data.obs_index[imagined] + 1], expected.next_state)
    np.testing.assert_allclose(data.rewards[imagined], expected.reward, rtol=1e-6)
    description = minari.load_dataset(f"{config.name}-v0").storage.metadata["description"]
    assert "MuJoCo's dynamics" in description
