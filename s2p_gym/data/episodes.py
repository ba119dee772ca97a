"""Episodes of an offline dataset: held-out splits and the frames that have predecessors.

Every model that is scored on held-out data (the generator, the dynamics ensemble) splits by
whole episodes, so that no held-out frame's neighbours were seen in training.
"""

from __future__ import annotations

import numpy as np

from s2p_gym.data.loader import OfflineData

__all__ = ["pair_targets", "split_episodes"]


def split_episodes(data: OfflineData, holdout_fraction: float, seed: int):
    """``(train_starts, holdout_starts)``: the first frame of each episode, split at random."""
    starts = np.unique(data.episode_start)
    if len(starts) < 2:
        raise ValueError("The dataset needs at least two episodes to hold one out.")
    rng = np.random.default_rng([seed, 0x5A5A])
    count = min(len(starts) - 1, max(1, round(holdout_fraction * len(starts))))
    holdout = np.sort(rng.choice(starts, size=count, replace=False))
    return np.setdiff1d(starts, holdout), holdout


def pair_targets(
    data: OfflineData, episode_starts: np.ndarray, predecessors: int = 1
) -> np.ndarray:
    """Frames with ``predecessors`` earlier frames in the same episode, inside the given
    episodes: the possible ends of a chain of that many recurrent steps."""
    if predecessors < 1:
        raise ValueError(f"predecessors must be >= 1, got {predecessors}.")
    frames = np.arange(len(data.episode_start))
    inside = np.isin(data.episode_start, episode_starts)
    return frames[inside & (frames - data.episode_start >= predecessors)]
