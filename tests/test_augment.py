"""``s2p-gym augment --states-only``: Algorithm 1's imagined transitions without frames."""

import dataclasses
import json
import warnings

import minari
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from tiny_models import tiny_dynamics, tiny_generator, tiny_offline_data

from s2p_gym import augment as augment_module
from s2p_gym import zoo
from s2p_gym.augment import AugmentConfig, augment, augmented_dataset_name
from s2p_gym.data import versions
from s2p_gym.data.build import BuildConfig, build_dataset
from s2p_gym.data.identity import data_identity
from s2p_gym.data.loader import load_offline_data
from s2p_gym.data.minari_ids import command_that_makes
from s2p_gym.data.mixing import MixedSampler
from s2p_gym.envs.synthetic_env import Imagination, SyntheticEnv, SyntheticVectorEnv
from s2p_gym.io import weights_sha256

STATES = "s2p/cartpole-swingup-random-states"
PIXELS = "s2p/cartpole-swingup-random"


def states_only_config(tmp_path, **overrides) -> AugmentConfig:
    if not (tmp_path / "dynamics").exists():  # one model for every config of a test
        tiny_dynamics(5, 1, members=3).save(tmp_path / "dynamics")
    fields = dict(dataset=STATES, dynamics=str(tmp_path / "dynamics"), states_only=True)
    return AugmentConfig(
        **{**fields, "horizon": 2, "transitions": 12, "batch_size": 4, **overrides}
    )


def test_a_states_only_augmentation_stores_flagged_imagined_states(tmp_path, tiny_cartpole_states):
    config = states_only_config(tmp_path)
    card = augment(config)
    assert card["dataset_id"] == "s2p/cartpole-swingup-random-states-s2p-v0"
    assert card["synthetic_transitions"] == 12 and card["image_size"] is None
    assert card["penalty"] == 2.0 and np.isfinite(card["uncertainty_mean"])
    # The models by their weights, so that experiments can tell rebuilt data apart.
    assert card["models"] == {
        "generator_sha256": None,
        "dynamics_sha256": weights_sha256(tmp_path / "dynamics"),
        "policy_sha256": None,
    }
    assert data_identity(card["dataset_id"])["models"] == card["models"]
    dataset = minari.load_dataset(card["dataset_id"])
    assert dataset.observation_space.shape == (5,)  # state vectors, as a states-only build
    assert dataset.env_spec.kwargs["obs_type"] == "state"
    real = load_offline_data(STATES, progress=False)
    data = load_offline_data(dataset, progress=False)
    assert data.frames_chw is None and data.synthetic.sum() == 12
    rewards, raws, uncertainties = [], [], []
    for episode in dataset.iterate_episodes():
        flags = episode.infos["synthetic"]
        context = int((~flags).sum())
        assert 1 <= context <= 3 and flags[context:].all() and len(flags) == context + 2
        source = int(episode.infos["source_frame"][0])
        np.testing.assert_array_equal(episode.observations[context - 1], real.states[source])
        rewards.append(episode.rewards[context - 1 :])
        raws.append(episode.infos["raw_reward"][context:])
        uncertainties.append(episode.infos["uncertainty"][context:])
    rewards, raws, uncertainties = map(np.concatenate, (rewards, raws, uncertainties))
    np.testing.assert_allclose(rewards, raws - 2.0 * uncertainties, rtol=1e-5, atol=1e-6)
    assert card["reward_mean"] == pytest.approx(rewards.mean())
    assert card["raw_reward_mean"] == pytest.approx(raws.mean())
    batch = MixedSampler(real, data, 0.5).sample(64, np.random.default_rng(0))
    assert 0 < batch["synthetic"].sum() < 64 and "pixels" not in batch
    # The pixel build holds the same states: starting from it gives the same transitions.
    from_pixels = augment(states_only_config(tmp_path, dataset=PIXELS, name="s2p/from-pixels"))
    assert from_pixels["image_size"] is None
    other = load_offline_data("s2p/from-pixels-v0", progress=False)
    assert other.frames_chw is None
    np.testing.assert_array_equal(other.states, data.states)
    np.testing.assert_array_equal(other.rewards, data.rewards)


def test_an_augmentation_takes_the_version_of_its_source(
    tmp_path, tiny_cartpole_states, monkeypatch
):
    """-s2p-v<N> is imagined from -v<N>: a version-less source is its newest local version,
    and the card names that versioned id."""
    (recipe,) = versions.VERSIONS["cartpole-swingup-random"]
    bumped = (recipe, dataclasses.replace(recipe, version=1, seed=1))
    monkeypatch.setitem(versions.VERSIONS, "cartpole-swingup-random", bumped)
    build_dataset(BuildConfig(name="cartpole-swingup-random", steps=250, states_only=True))
    card = augment(states_only_config(tmp_path))
    assert card["dataset_id"] == "s2p/cartpole-swingup-random-states-s2p-v1"
    assert card["source_dataset"] == card["config"]["dataset"] == f"{STATES}-v1"
    old = augment(states_only_config(tmp_path, dataset=f"{STATES}-v0"))
    assert old["dataset_id"] == "s2p/cartpole-swingup-random-states-s2p-v0"
    assert old["source_dataset"] == f"{STATES}-v0"


def test_split_work_imagines_states_only_in_its_workers(
    tmp_path, tiny_cartpole_states, monkeypatch
):
    # A worker's set-up and one job, in this process: the pool itself is the pixel path's.
    monkeypatch.setattr(augment_module, "_WORKER", {})
    config = states_only_config(tmp_path, workers=2)
    augment_module._init_worker(config)
    assert augment_module._WORKER["error"] is None
    episodes = augment_module._generate_batch((1, 3))
    assert len(episodes) == 3
    for episode in episodes:
        assert episode.observations.shape[1:] == (5,) and episode.infos["synthetic"][-1]


def test_states_only_takes_no_frames_and_a_states_source_needs_it(tmp_path, tiny_cartpole_states):
    for given in ({"oracle": True}, {"generator": str(tmp_path / "generator")}):
        with pytest.raises(ValueError, match="--states-only draws no frames"):
            augment(states_only_config(tmp_path, **given))
    with pytest.raises(ValueError, match="pass --states-only"):
        augment(states_only_config(tmp_path, states_only=False))  # default name
    with pytest.raises(ValueError, match="pass --states-only"):
        augment(states_only_config(tmp_path, states_only=False, name="s2p/x"))
    assert not list((tiny_cartpole_states / "s2p").glob("x-v*"))


def test_the_states_only_augmented_id():
    for source in ("s2p/cheetah-run-mixed-v0", "s2p/cheetah-run-mixed-states"):
        assert (
            augmented_dataset_name(source, states_only=True) == "s2p/cheetah-run-mixed-states-s2p"
        )
    with pytest.raises(ValueError, match="augmented"):
        augmented_dataset_name("s2p/cheetah-run-mixed-states-s2p", states_only=True)
    command = command_that_makes("s2p/reacher-easy-random-states-s2p")
    assert command.startswith("s2p-gym augment --dataset s2p/reacher-easy-random-states ")
    assert "--states-only" in command and "--generator" not in command
    assert "zero-shot walker-run" in command_that_makes("s2p/walker-run-mixed-s2p")
    assert "--states-only" in command_that_makes("s2p/walker-run-mixed-states-s2p")


def test_a_states_only_id_is_made_on_first_load_with_the_zoos_dynamics(
    tmp_path, monkeypatch, tiny_recipes
):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    tiny_recipes(steps=250, image_size=16)
    augmented = minari.load_dataset("s2p/cartpole-swingup-random-states-s2p", download=True)
    assert augmented.spec.dataset_id == "s2p/cartpole-swingup-random-states-s2p-v0"
    assert minari.load_dataset(STATES).total_steps == 250  # its source, states only
    assert load_offline_data(augmented, progress=False).synthetic.sum() == 250
    # Loaded again, it is checked against the zoo's weights: today's load silently; a card
    # naming other weights (the entry retrained since), or none (made before cards named
    # them), warns.
    card_path = tmp_path / "minari" / augmented.spec.dataset_id / "card.json"
    card = json.loads(card_path.read_text())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        minari.load_dataset("s2p/cartpole-swingup-random-states-s2p")
    retrained = card | {"models": card["models"] | {"dynamics_sha256": "0" * 64}}
    card_path.write_text(json.dumps(retrained))
    with pytest.warns(UserWarning, match="other dynamics weights than the zoo's"):
        minari.load_dataset("s2p/cartpole-swingup-random-states-s2p")
    card_path.write_text(json.dumps({k: v for k, v in card.items() if k != "models"}))
    with pytest.warns(UserWarning, match="records no model hashes"):
        minari.load_dataset("s2p/cartpole-swingup-random-states-s2p")
    stepped_by_mujoco = card | {  # --oracle-dynamics: no zoo model made it
        "config": card["config"] | {"oracle_dynamics": True},
        "models": card["models"] | {"dynamics_sha256": None},
    }
    card_path.write_text(json.dumps(stepped_by_mujoco))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        minari.load_dataset("s2p/cartpole-swingup-random-states-s2p")
    monkeypatch.setattr(zoo, "SHIPPED", tmp_path / "nothing-shipped")  # a task without models
    with pytest.raises(FileNotFoundError, match="--states-only"):
        minari.load_dataset("s2p/walker-run-random-states-s2p", download=True)


def test_a_states_only_imagination_steps_without_a_generator():
    data = tiny_offline_data(6, 2)
    data.frames_chw = None
    dynamics = tiny_dynamics(6, 2, members=3)
    with pytest.raises(ValueError, match="states_only=True"):
        Imagination(dynamics, tiny_generator(6), data, task="reacher-easy")
    with pytest.raises(ValueError, match="generator=None"):
        Imagination(dynamics, tiny_generator(6), data, task="reacher-easy", states_only=True)
    imagination = Imagination(dynamics, None, data, task="reacher-easy", states_only=True)
    assert imagination.image_size is None
    env = SyntheticEnv(imagination=imagination, obs_type="state", horizon=3)
    check_env(env, skip_render_check=True)
    vector = SyntheticVectorEnv(4, imagination=imagination, obs_type="state", horizon=2)
    observations, _ = vector.reset(seed=0)
    for _ in range(3):  # through an autoreset
        observations, *_ = vector.step(np.zeros((4, 2)))
    assert observations.shape == (4, 6)
    with pytest.raises(ValueError, match="obs_type='state'"):
        SyntheticEnv(imagination=imagination)


def test_reacher_rewards_from_the_next_state_are_the_suites():
    from dm_control import suite

    from s2p_gym.envs import next_state_rewards
    from s2p_gym.envs.next_state_rewards import reacher_easy_reward

    env = suite.load("reacher", "easy", task_kwargs={"random": 0})
    env.reset()  # the task sets the target's size here
    physics = env.physics
    radii = physics.named.model.geom_size[["target", "finger"], 0].sum()
    radius = (
        next_state_rewards.REACHER_EASY_TARGET_RADIUS + next_state_rewards.REACHER_FINGER_RADIUS
    )
    assert radius == pytest.approx(radii)
    rewards, expected = [], []
    for offset in (0.0, 0.03, 0.055, 0.065, 0.2):  # the target moved onto the finger, then off
        physics.named.model.geom_pos["target", :2] = physics.named.data.geom_xpos["finger", :2]
        physics.named.model.geom_pos["target", 0] += offset
        physics.forward()
        state = np.zeros((1, 6), np.float32)
        state[0, next_state_rewards.REACHER_TO_TARGET] = physics.finger_to_target()
        rewards.append(float(reacher_easy_reward(state, state)[0]))
        expected.append(4.0 * env.task.get_reward(physics))  # 4 physics steps per policy step
    assert rewards == expected == [4.0, 4.0, 4.0, 0.0, 0.0]


def test_ball_in_cup_rewards_from_the_next_state_are_the_suites():
    from dm_control import suite

    from s2p_gym.envs.next_state_rewards import ball_in_cup_catch_reward

    env = suite.load("ball_in_cup", "catch", task_kwargs={"random": 0})
    physics = env.physics
    rewards, expected = [], []
    for dx, dz in ((0.0, 0.0), (0.02, -0.02), (0.024, 0.0), (0.0, 0.026), (0.1, 0.3)):
        physics.data.qpos[:] = (0.1, -0.05, 0.0, 0.0)  # the cup somewhere, then the ball
        physics.forward()
        physics.data.qpos[2:] += physics.ball_to_target() + (dx, dz)
        physics.forward()
        state = np.concatenate([physics.data.qpos, physics.data.qvel])[None]
        rewards.append(float(ball_in_cup_catch_reward(state, state)[0]))
        expected.append(4.0 * env.task.get_reward(physics))  # 4 physics steps per policy step
    assert rewards == expected == [4.0, 4.0, 4.0, 0.0, 0.0]


def test_next_state_rewards_replace_the_reward_head_and_need_a_name(tmp_path, monkeypatch):
    from s2p_gym.envs.next_state_rewards import reacher_easy_reward

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    build_dataset(BuildConfig(name="reacher-easy-random", steps=1, states_only=True))
    tiny_dynamics(6, 2, members=3).save(tmp_path / "dynamics")
    config = AugmentConfig(
        dataset="s2p/reacher-easy-random-states",
        dynamics=str(tmp_path / "dynamics"),
        states_only=True,
        transitions=12,
        reward="next-state",
    )
    with pytest.raises(ValueError, match="--name s2p/reacher-easy-random-states-s2p-next-state"):
        augment(config)
    card = augment(dataclasses.replace(config, name="s2p/reacher-next-state"))
    assert card["config"]["reward"] == "next-state"
    for episode in minari.load_dataset("s2p/reacher-next-state-v0").iterate_episodes():
        imagined = episode.infos["synthetic"]
        raw = episode.infos["raw_reward"][imagined]
        next_states = episode.observations[imagined]  # the observation each imagined step ends in
        np.testing.assert_array_equal(raw, reacher_easy_reward(next_states, next_states))
    with pytest.raises(ValueError, match="reacher-easy"):  # the tasks that have one, before loading
        augment(states_only_config(tmp_path, name="s2p/cartpole-next", reward="next-state"))
