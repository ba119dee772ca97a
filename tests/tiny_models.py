"""Tiny untrained models for tests that need a generator or a dynamics ensemble to exist, not
to be good: a few thousand parameters, deterministic for a seed."""

import torch

from s2p_gym.models.dynamics import DynamicsEnsemble, EnsembleConfig
from s2p_gym.models.generator import GeneratorConfig, S2PGenerator


def tiny_generator(state_dim: int, image_size: int = 16, seed: int = 0) -> S2PGenerator:
    torch.manual_seed(seed)
    config = GeneratorConfig(
        state_dim=state_dim,
        image_size=image_size,
        w_dim=16,
        mapping_layers=2,
        base_channels=4,
        max_channels=16,
        mat_hidden=4,
    )
    return S2PGenerator(config).eval()


def tiny_dynamics(state_dim: int, action_dim: int, members: int = 2) -> DynamicsEnsemble:
    config = EnsembleConfig(state_dim=state_dim, action_dim=action_dim, members=members, hidden=16)
    return DynamicsEnsemble(config).eval()
