"""Tiny untrained models for tests that need a generator or a dynamics ensemble to exist, not
to be good: a few thousand parameters, deterministic for a seed."""

import torch

from s2p_gym.models.dynamics import DynamicsEnsemble, EnsembleConfig
from s2p_gym.models.generator import GeneratorConfig, S2PGenerator


def tiny_generator(state_dim: int, image_size: int = 16, seed: int = 0, **settings) -> S2PGenerator:
    """An untrained generator of the smallest widths; ``settings`` are other config fields."""
    torch.manual_seed(seed)
    config = GeneratorConfig(
        state_dim=state_dim,
        image_size=image_size,
        w_dim=16,
        mapping_layers=2,
        base_channels=4,
        max_channels=16,
        mat_hidden=4,
        **settings,
    )
    return S2PGenerator(config).eval()


def tiny_dynamics(state_dim: int, action_dim: int, members: int = 2) -> DynamicsEnsemble:
    config = EnsembleConfig(state_dim=state_dim, action_dim=action_dim, members=members, hidden=16)
    return DynamicsEnsemble(config).eval()


def tiny_offline_data(
    state_dim: int,
    action_dim: int,
    size: int = 16,
    episodes: int = 3,
    steps: int = 10,
    seed: int = 0,
    real_context: int | None = None,
):
    """Random episodes of ``steps`` transitions (``steps + 1`` frames each) as an
    :class:`~s2p_gym.data.loader.OfflineData`; with ``real_context``, shaped like an augmented
    dataset's: that many real transitions per episode, then imagined ones (flagged)."""
    import numpy as np

    from s2p_gym.data.loader import OfflineData

    rng = np.random.default_rng(seed)
    frames = episodes * (steps + 1)
    obs_index = np.concatenate([np.arange(steps) + e * (steps + 1) for e in range(episodes)])
    timeouts = np.zeros(len(obs_index), bool)
    timeouts[steps - 1 :: steps] = True
    synthetic = None
    if real_context is not None:
        synthetic = np.tile(np.arange(steps) >= real_context, episodes)
    return OfflineData(
        frames_chw=rng.integers(0, 256, (frames, 3, size, size), dtype=np.uint8),
        states=rng.normal(size=(frames, state_dim)).astype(np.float32),
        episode_start=np.repeat(np.arange(episodes) * (steps + 1), steps + 1).astype(np.int64),
        obs_index=obs_index.astype(np.int64),
        actions=rng.uniform(-1, 1, (len(obs_index), action_dim)).astype(np.float32),
        rewards=rng.random(len(obs_index)).astype(np.float32),
        terminals=np.zeros(len(obs_index), bool),
        timeouts=timeouts,
        synthetic=synthetic,
    )
