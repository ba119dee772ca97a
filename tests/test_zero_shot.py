"""Zero-shot tasks: cheetah-jump relabelling + augmentation, walker-run generated pixels."""

import json
import warnings

import minari
import numpy as np
import pytest
from tiny_models import tiny_dynamics, tiny_generator

from s2p_gym.augment import AugmentConfig
from s2p_gym.data.build import BuildConfig, build_dataset
from s2p_gym.data.loader import load_offline_data
from s2p_gym.first_load import warn_if_other_zoo_models
from s2p_gym.io import weights_sha256
from s2p_gym.zero_shot import (
    CheetahJumpConfig,
    WalkerRunConfig,
    cheetah_jump,
    jump_reward_from_states,
    walker_run,
)

SIZE = 16


@pytest.fixture(autouse=True)
def _isolated(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))


def save_tiny_models(folder, state_dim: int, action_dim: int) -> tuple[str, str]:
    tiny_generator(state_dim, SIZE).save(folder / "generator")
    tiny_dynamics(state_dim, action_dim).save(folder / "dynamics")
    return str(folder / "generator"), str(folder / "dynamics")


def test_jump_reward_counts_the_policy_step_when_the_torso_is_high_enough():
    initial = np.zeros((3, 17), np.float32)
    after = np.zeros((3, 17), np.float32)
    after[:, 0] = [0.31, 0.29, -0.5]
    np.testing.assert_array_equal(jump_reward_from_states(after, initial), [4.0, 0.0, 0.0])


def test_cheetah_jump_relabels_and_augments_from_high_states(tmp_path):
    build_dataset(BuildConfig(name="cheetah-run-random", steps=250, image_size=SIZE))
    generator, dynamics = save_tiny_models(tmp_path, 17, 6)
    augmentation = AugmentConfig(
        dataset="s2p/cheetah-run-random", generator=generator, dynamics=dynamics, transitions=8
    )
    config = CheetahJumpConfig(augment=augmentation, min_height=-0.1)
    cards = cheetah_jump(config)
    relabelled = load_offline_data("s2p/cheetah-jump-random", progress=False)
    source = load_offline_data("s2p/cheetah-run-random", progress=False)
    np.testing.assert_array_equal(relabelled.frames_chw, source.frames_chw)
    expected = jump_reward_from_states(
        relabelled.states[relabelled.obs_index + 1], relabelled.states[:1]
    )
    np.testing.assert_array_equal(relabelled.rewards, expected)
    augmented = minari.load_dataset("s2p/cheetah-jump-random-s2p-v0")
    assert cards["augmented"]["synthetic_transitions"] == 8
    assert cards["augmented"]["config"]["dynamics"] == dynamics  # as named, not resolved
    for episode in augmented.iterate_episodes():
        flags = episode.infos["synthetic"]
        start = int(episode.infos["source_frame"][0])
        assert relabelled.states[start, 0] > -0.1  # only high start states
        raw = episode.infos["raw_reward"][flags]
        assert set(np.unique(raw)) <= {0.0, 4.0}  # the jump reward, not the ensemble's
    with pytest.raises(ValueError, match="cheetah-run"):
        cheetah_jump(CheetahJumpConfig(AugmentConfig(dataset="s2p/walker-walk-mixed")))


def test_walker_run_pixels_start_from_the_real_reset_frame(tmp_path):
    import gymnasium as gym

    build_dataset(BuildConfig(name="walker-run-random", steps=500, states_only=True))
    generator, _ = save_tiny_models(tmp_path, 24, 6)
    registered = dict(gym.spec("S2P/WalkerRun-v0").kwargs)
    card = walker_run(
        WalkerRunConfig(states_dataset="s2p/walker-run-random-states", generator=generator)
    )
    assert card["dataset_id"] == "s2p/walker-run-random-s2p-v0" and card["steps"] == 500
    assert card["models"] == {"generator_sha256": weights_sha256(generator)}
    assert card["models_of"] is None  # a folder named: no zoo entry to compare with
    episode = next(minari.load_dataset("s2p/walker-run-random-s2p-v0").iterate_episodes())
    states = next(minari.load_dataset("s2p/walker-run-random-states").iterate_episodes())
    pixels = episode.observations["pixels"]
    assert pixels.shape == (501, SIZE, SIZE, 3) and pixels.dtype == np.uint8
    np.testing.assert_array_equal(episode.observations["state"], states.observations)
    np.testing.assert_array_equal(episode.rewards, states.rewards)
    assert not episode.infos["synthetic"][0] and episode.infos["synthetic"][1:].all()
    # the dataset's env spec is a copy: the registered env keeps its own settings
    assert gym.spec("S2P/WalkerRun-v0").kwargs == registered

    env = gym.make("S2P/WalkerRun-v0", image_size=SIZE).unwrapped
    real_first = env.render_physics_state(states.infos["physics"][0], states.infos["scene"][0])
    env.close()
    np.testing.assert_array_equal(pixels[0], real_first)


def test_zero_shot_walker_run_pixels_say_when_the_zoo_generator_changed(tmp_path):
    from s2p_gym import zoo

    folder = tmp_path / "s2p" / "walker-run-random-s2p-v0"
    folder.mkdir(parents=True)
    today = weights_sha256(zoo.entry("walker-walk").folder)
    card = {
        "kind": "random-s2p",
        "task": "walker-run",
        "config": {"generator": None},
        "models": {"generator_sha256": today},
        "models_of": "walker-walk",
    }
    (folder / "card.json").write_text(json.dumps(card))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_if_other_zoo_models("s2p/walker-run-random-s2p-v0", tmp_path)
    for changed, match in (
        (
            {"models": {"generator_sha256": "0" * 64}},
            "other generator weights than the zoo's walker-walk entry",
        ),
        ({"models": None}, "records no model hashes"),  # a card from before models were named
    ):
        (folder / "card.json").write_text(json.dumps(card | changed))
        with pytest.warns(UserWarning, match=match):
            warn_if_other_zoo_models("s2p/walker-run-random-s2p-v0", tmp_path)


def test_cheetah_jump_augmentations_say_when_the_cheetah_run_entry_changed(tmp_path):
    from s2p_gym import zoo

    folder = tmp_path / "s2p" / "cheetah-jump-mixed-s2p-v1"
    folder.mkdir(parents=True)
    today = weights_sha256(zoo.entry("cheetah-run").folder)
    card = {  # what zero-shot cheetah-jump's augmentation records with the zoo's models
        "kind": "s2p",
        "task": "cheetah-jump",
        "config": {"generator": None, "dynamics": None},
        "models": {"generator_sha256": today, "dynamics_sha256": today},
    }
    (folder / "card.json").write_text(json.dumps(card))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_if_other_zoo_models("s2p/cheetah-jump-mixed-s2p-v1", tmp_path)
    retrained = card | {"models": {"generator_sha256": "0" * 64, "dynamics_sha256": today}}
    (folder / "card.json").write_text(json.dumps(retrained))
    with pytest.warns(UserWarning, match="other generator weights than the zoo's cheetah-run"):
        warn_if_other_zoo_models("s2p/cheetah-jump-mixed-s2p-v1", tmp_path)
