"""External learners without glue: the stacked-pixel env wrapper, the torchrl replay buffer,
the exports (npz / D4RL keys / d3rlpy) and the torch IterableDataset of mixed batches.

Tiny in-memory data (16 px frames); the torchrl and d3rlpy tests run where those libraries
are installed (d3rlpy pins another gymnasium: benchmarks/check_external_learners.py runs it).
"""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tiny_models import tiny_offline_data

from s2p_gym.data.loader import OfflineData
from s2p_gym.data.mixing import MixedBatches, MixedSampler, draw_batch
from s2p_gym.envs.wrappers import StackedPixels, make_stacked
from s2p_gym.offline.adapters import (
    d3rlpy_arrays,
    d4rl_arrays,
    export_arrays,
    load_npz,
    to_d3rlpy,
    to_npz,
    to_torchrl,
)

SIZE, STATE_DIM, ACTION_DIM = 16, 6, 2


def flagged_data(episodes: int = 4, steps: int = 8, context: int = 3, seed: int = 0):
    """Episodes shaped like an S2P-augmented dataset's: ``context`` real transitions, then
    imagined ones (flag True); every action is unique, so a row identifies its transition."""
    return tiny_offline_data(STATE_DIM, ACTION_DIM, SIZE, episodes, steps, seed, context)


def real_data(seed: int = 1) -> OfflineData:
    data = flagged_data(seed=seed)
    data.synthetic = None
    return data


def rows_of(data: OfflineData, actions: np.ndarray) -> np.ndarray:
    """The transition index of each action (actions are unique per row)."""
    matches = (actions[:, None, :] == data.actions[None]).all(-1)
    assert (matches.sum(1) == 1).all()
    return matches.argmax(1)


# -- the env wrapper ---------------------------------------------------------------------------


class RecordFrames(gym.Wrapper):
    """Keeps every frame the env returns, so the stacks can be checked against them."""

    def __init__(self, env):
        super().__init__(env)
        self.frames = []

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self.frames = [observation["pixels"]]
        return observation, info

    def step(self, action):
        result = self.env.step(action)
        self.frames.append(result[0]["pixels"])
        return result


def test_stacks_are_the_last_frames_channel_first_as_the_loader_stacks_them():
    recorder = RecordFrames(gym.make("S2P/ReacherEasy-v0", image_size=SIZE))
    env = StackedPixels(recorder, frame_stack=3)
    assert env.observation_space == gym.spaces.Box(0, 255, (9, SIZE, SIZE), np.uint8)
    stacks = [env.reset(seed=0)[0]]
    for _ in range(4):
        stacks.append(env.step(env.action_space.sample())[0])
    frames = np.stack(recorder.frames).transpose(0, 3, 1, 2)
    newest = np.concatenate([frames[i] for i in (2, 3, 4)])
    np.testing.assert_array_equal(stacks[-1], newest)
    np.testing.assert_array_equal(stacks[0], np.concatenate([frames[0]] * 3))
    # the same stacks as the offline data gives an episode of these frames
    episode = OfflineData(
        frames_chw=frames,
        states=np.zeros((len(frames), 1), np.float32),
        episode_start=np.zeros(len(frames), np.int64),
        obs_index=np.arange(len(frames) - 1),
        actions=np.zeros((len(frames) - 1, 2), np.float32),
        rewards=np.zeros(len(frames) - 1, np.float32),
        terminals=np.zeros(len(frames) - 1, bool),
        timeouts=np.zeros(len(frames) - 1, bool),
    )
    np.testing.assert_array_equal(np.stack(stacks), episode.stack_frames(np.arange(5), 3))
    env.close()


# check_env warns that it was handed a wrapper: checking the wrapper is the point here.
CHECKING_A_WRAPPER = pytest.mark.filterwarnings("ignore:.*different from the unwrapped")


@CHECKING_A_WRAPPER
def test_stacked_real_env_passes_check_env_and_recreates_from_its_spec():
    env = make_stacked("S2P/CheetahRun-v0", frame_stack=2, image_size=SIZE)
    assert env.observation_space.shape == (6, SIZE, SIZE)
    check_env(env, skip_render_check=True)
    again = gym.make(env.spec)
    assert isinstance(again, StackedPixels) and again.observation_space == env.observation_space
    env.close()
    again.close()
    with pytest.raises(ValueError, match="obs_type='pixels'"):
        make_stacked("S2P/ReacherEasy-v0", obs_type="state")
    with pytest.raises(ValueError, match="frame_stack"):
        make_stacked("S2P/ReacherEasy-v0", frame_stack=0, image_size=SIZE)


def tiny_imagination():
    # imported here: the synthetic env needs gymnasium >= 1.1 (AutoresetMode), and d3rlpy's
    # gymnasium 1.0.0 must still collect this file
    from tiny_models import tiny_dynamics, tiny_generator

    from s2p_gym.envs.synthetic_env import Imagination

    generator, dynamics = tiny_generator(STATE_DIM, SIZE), tiny_dynamics(STATE_DIM, ACTION_DIM)
    return Imagination(dynamics, generator, real_data(), task="reacher-easy", device="cpu")


@CHECKING_A_WRAPPER
def test_stacked_synthetic_env_passes_check_env_and_stacks_its_frames():
    imagination = tiny_imagination()
    env = make_stacked("S2P/Synthetic-v0", imagination=imagination, render_mode="rgb_array")
    check_env(env, skip_render_check=True)
    first, _ = env.reset(seed=3, options={"start_frame": 5})
    start = env.unwrapped.imagination.data.frames_chw[5]
    np.testing.assert_array_equal(first, np.concatenate([start] * 3))
    stack, *_ = env.step(np.zeros(ACTION_DIM, np.float32))
    np.testing.assert_array_equal(stack[:6], first[3:])
    np.testing.assert_array_equal(stack[6:], env.unwrapped.render().transpose(2, 0, 1))


def test_torchrl_gym_wrapper_reads_the_stacked_env():
    pytest.importorskip("torchrl")
    from torchrl.envs import GymWrapper

    env = GymWrapper(make_stacked("S2P/ReacherEasy-v0", image_size=SIZE))
    rollout = env.rollout(3)
    assert rollout["observation"].shape == (3, 9, SIZE, SIZE)
    assert rollout["observation"].dtype == torch.uint8
    env.close()


# -- npz, D4RL keys ------------------------------------------------------------------------------


def test_npz_keeps_the_synthetic_flag_of_every_transition(tmp_path):
    data = flagged_data()
    arrays = load_npz(to_npz(data, tmp_path / "augmented.npz"))
    np.testing.assert_array_equal(arrays["synthetic"], data.synthetic)
    d4rl = d4rl_arrays(arrays)
    assert d4rl["observations"] is arrays["obs"] and d4rl["next_observations"] is arrays["next_obs"]
    np.testing.assert_array_equal(d4rl["synthetic"], data.synthetic)
    assert {"actions", "rewards", "terminals", "timeouts"} <= set(d4rl)
    with pytest.raises(ValueError, match="state-only"):
        d4rl_arrays({"state": arrays["state"]})


def test_npz_of_a_mixed_sampler_holds_the_ratio_and_flags_imagined_rows(tmp_path):
    real, augmented = real_data(), flagged_data()
    sampler = MixedSampler(real, augmented, real_fraction=0.25)
    arrays = load_npz(to_npz(sampler, tmp_path / "mixed.npz", num_samples=4000, seed=0))
    flags = arrays["synthetic"]
    assert 1 - flags.mean() == pytest.approx(0.25, abs=0.02)  # sd of the share: 0.007
    imagined = rows_of(augmented, arrays["action"][flags])
    assert augmented.synthetic[imagined].all()  # never a real context transition
    np.testing.assert_array_equal(arrays["obs"][flags], augmented.batch(imagined)["pixels"])
    rows_of(real, arrays["action"][~flags])
    with pytest.raises(ValueError, match="num_samples"):
        export_arrays(sampler)


# -- d3rlpy ------------------------------------------------------------------------------------


def test_d3rlpy_arrays_cut_augmented_episodes_into_real_and_imagined_runs():
    data = flagged_data(episodes=2, steps=8, context=3)
    arrays = d3rlpy_arrays(data)
    # 2 episodes x (3 real + 5 imagined) transitions, each run closed by its final observation
    assert len(arrays["observations"]) == len(data) + 4 and arrays["timeouts"].sum() == 4
    real = ~arrays["is_padding"]
    np.testing.assert_array_equal(arrays["synthetic"][real], data.synthetic)
    np.testing.assert_array_equal(arrays["observations"][real], data.batch(np.arange(16))["pixels"])
    # every run is one flag; the real run's last next observation is the first imagined one
    ends = np.flatnonzero(arrays["timeouts"])
    runs = np.split(np.arange(len(arrays["synthetic"])), ends[:-1] + 1)
    assert all(len(set(arrays["synthetic"][run])) == 1 for run in runs)
    np.testing.assert_array_equal(
        arrays["observations"][3], data.batch(np.array([2]))["next_pixels"][0]
    )
    imagined = d3rlpy_arrays(data, synthetic_only=True)
    assert imagined["synthetic"].all() and (~imagined["is_padding"]).sum() == data.synthetic.sum()
    with pytest.raises(TypeError, match="to_d3rlpy"):
        d3rlpy_arrays(MixedSampler(real_data(), data))


def test_d3rlpy_arrays_of_states_hold_each_rows_state_and_refuse_unknown_kinds():
    data = flagged_data(episodes=2, steps=8, context=3)
    arrays = d3rlpy_arrays(data, observation="state")
    pixels = d3rlpy_arrays(data)
    real = ~arrays["is_padding"]
    assert arrays["observations"].dtype == np.float32 and arrays["observations"].ndim == 2
    np.testing.assert_array_equal(arrays["observations"][real], data.batch(np.arange(16))["state"])
    # the final observation of the first run is the next state of its last transition
    np.testing.assert_array_equal(
        arrays["observations"][3], data.batch(np.array([2]))["next_state"][0]
    )
    for key in ("actions", "rewards", "terminals", "timeouts", "synthetic"):
        np.testing.assert_array_equal(arrays[key], pixels[key])
    with pytest.raises(ValueError, match="'pixels' or 'state'"):
        d3rlpy_arrays(data, observation="latent")


def test_to_d3rlpy_names_the_extra_when_d3rlpy_is_missing(monkeypatch):
    monkeypatch.setitem(sys.modules, "d3rlpy", None)
    with pytest.raises(ImportError, match=r"s2p-gym\[d3rlpy\]"):
        to_d3rlpy(flagged_data())


def test_to_d3rlpy_of_a_mixed_sampler_draws_the_ratio():
    d3rlpy = pytest.importorskip("d3rlpy")
    real, augmented = real_data(), flagged_data()
    buffer = to_d3rlpy(MixedSampler(real, augmented, real_fraction=0.25))
    assert isinstance(buffer, d3rlpy.dataset.MixedReplayBuffer)
    batch = buffer.sample_transition_batch(64)
    actions = batch.actions
    real_rows = (actions[:, None, :] == real.actions[None]).all(-1).any(1)
    imagined = (actions[:, None, :] == augmented.actions[None]).all(-1)
    assert real_rows.sum() == 16 and imagined.any(1).sum() == 48
    assert augmented.synthetic[imagined.argmax(1)[imagined.any(1)]].all()
    sizing = buffer.sample_transition()  # what d3rlpy's fit sizes its networks from
    assert sizing.observation.shape == (9, SIZE, SIZE)
    dataset = to_d3rlpy(augmented)
    assert dataset.transition_count == len(augmented)


# -- torchrl -----------------------------------------------------------------------------------


def test_torchrl_buffer_samples_the_loader_transitions_with_their_flag():
    pytest.importorskip("torchrl")
    data = flagged_data()
    buffer = to_torchrl(data, batch_size=32)
    assert len(buffer) == len(data)
    batch = buffer.sample()
    rows = batch["row"].numpy()
    expected = data.batch(rows)
    np.testing.assert_array_equal(batch["observation"].numpy(), expected["pixels"])
    np.testing.assert_array_equal(batch["next", "observation"].numpy(), expected["next_pixels"])
    np.testing.assert_array_equal(batch["action"].numpy(), expected["action"])
    np.testing.assert_array_equal(batch["next", "reward"].numpy()[:, 0], expected["reward"])
    np.testing.assert_array_equal(batch["next", "truncated"].numpy()[:, 0], expected["timeout"])
    np.testing.assert_array_equal(batch["synthetic"].numpy(), data.synthetic[rows])
    assert batch["observation"].dtype == torch.uint8 and batch["next", "done"].shape == (32, 1)
    everything = buffer[:]
    np.testing.assert_array_equal(everything["synthetic"].numpy(), data.synthetic)


def test_torchrl_buffer_of_a_mixed_sampler_holds_the_ratio():
    pytest.importorskip("torchrl")
    real, augmented = real_data(), flagged_data()
    buffer = to_torchrl(MixedSampler(real, augmented, real_fraction=0.3), batch_size=25)
    shares = []
    for _ in range(200):
        batch = buffer.sample()
        flags = batch["synthetic"].numpy()
        shares.append(1 - flags.mean())
        imagined = rows_of(augmented, batch["action"].numpy()[flags])
        assert augmented.synthetic[imagined].all()
        rows_of(real, batch["action"].numpy()[~flags])
    assert np.mean(shares) == pytest.approx(0.3, abs=0.015)  # sd of the mean share: 0.006


def test_to_torchrl_names_the_extra_when_torchrl_is_missing(monkeypatch):
    monkeypatch.setitem(sys.modules, "torchrl", None)
    with pytest.raises(ImportError, match=r"s2p-gym\[torchrl\]"):
        to_torchrl(flagged_data())


# -- torch IterableDataset -------------------------------------------------------------------------


def test_mixed_batches_feed_a_dataloader_at_the_ratio():
    real, augmented = real_data(), flagged_data()
    sampler = MixedSampler(real, augmented, real_fraction=0.5)
    batches = list(
        torch.utils.data.DataLoader(MixedBatches(sampler, 40, batches=50), batch_size=None)
    )
    assert len(batches) == 50 and batches[0]["pixels"].shape == (40, 9, SIZE, SIZE)
    share = 1 - torch.cat([batch["synthetic"] for batch in batches]).float().mean().item()
    assert share == pytest.approx(0.5, abs=0.03)  # sd of the share: 0.011
    plain = draw_batch(augmented, 8, np.random.default_rng(0))
    np.testing.assert_array_equal(
        plain["synthetic"], augmented.synthetic[rows_of(augmented, plain["action"])]
    )


def test_mixed_batches_workers_split_the_pass_and_draw_differently():
    stream = MixedBatches(real_data(), 4, seed=1, batches=5)
    loader = torch.utils.data.DataLoader(stream, batch_size=None, num_workers=2)
    actions = [batch["action"] for batch in loader]
    assert len(actions) == 5
    assert not torch.equal(actions[0], actions[1])  # worker 0 and worker 1
    with pytest.raises(TypeError, match="OfflineData or a MixedSampler"):
        MixedBatches({"obs": np.zeros(3)})
