"""``s2p-gym train eta``: the rollout policy of a random dataset's augmentation.

For the random datasets the paper's rollout policy eta is a state-based offline RL policy
trained on the dataset's own states (section 3.2, Table 2 compares it with uniform random),
not an online-trained expert: the imagined transitions should come from a policy the data
can support. This trains one of the offline learners on the dataset's state vectors
(:class:`~s2p_gym.offline.latent_features.LatentData` with the states as the features; minutes
on a CPU), scores it on the real env's state observations, and leaves the learner in the run
folder, which ``s2p-gym augment --policy RUN`` takes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from s2p_gym.config import Inline
from s2p_gym.data.ids import DatasetId, dataset_name
from s2p_gym.data.loader import load_offline_data
from s2p_gym.offline.latent_features import LatentData
from s2p_gym.offline.train import OfflineTrainConfig, state_evaluator, train
from s2p_gym.training.run import RunConfig

__all__ = ["StatePolicyConfig", "train_state_policy"]


@dataclass
class StatePolicyConfig:
    """Arguments of ``s2p-gym train eta``."""

    dataset: str = "s2p/reacher-easy-random"
    """The dataset whose states and actions the policy learns from (and later augments)."""
    seed: int = 0
    """Seed of the batches, the initialisation and the evaluation episodes."""
    train: Inline[OfflineTrainConfig] = field(
        default_factory=lambda: OfflineTrainConfig(
            steps=20_000, eval_every=5_000, eval_episodes=5, log_every=500
        )
    )
    """The learner (IQL by default) and its schedule."""
    run: Inline[RunConfig] = field(
        default_factory=lambda: RunConfig(out="runs/eta/{dataset}", threads=1)
    )
    """The run folder, resume flag, device and threads."""


def train_state_policy(config: StatePolicyConfig) -> dict[str, Any]:
    """Trains the rollout policy of ``config``; returns the run's summary."""
    task = DatasetId.from_id_or_folder(config.dataset).task
    data = load_offline_data(config.dataset)
    source = LatentData(data, data.states)
    evaluator = state_evaluator(config.train, task, config.seed)
    metadata = {"dataset": config.dataset, "role": "rollout policy eta (state-based)"}
    run = config.run.filled(dataset=dataset_name(config.dataset))
    return train(config.train, source, run, task, config.seed, evaluator, metadata)
