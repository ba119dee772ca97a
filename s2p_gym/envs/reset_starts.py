"""Start frames from the real environment's resets, for a synthetic env without a dataset.

An imagined episode starts from a real ``(I_0, s_0)``. With a dataset those are its frames;
without one they are the real env's own resets: ``count`` of them, seeded, rendered once when
the synthetic env is made (the DMC tasks randomise only their initial state, so a few hundred
resets cover the start distribution that a policy meets in the real env).
"""

from __future__ import annotations

import numpy as np

from s2p_gym.data.loader import OfflineData
from s2p_gym.tasks import get_task

__all__ = ["reset_starts"]


def reset_starts(task: str, image_size: int, count: int = 256, seed: int = 0):
    """An :class:`~s2p_gym.data.loader.OfflineData` of ``count`` one-frame episodes: the real
    env of ``task`` reset with seeds ``seed .. seed + count - 1``, at ``image_size``."""
    import gymnasium as gym

    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"count must be an int >= 1, got {count!r}.")
    spec = get_task(task)
    env = gym.make(spec.env_id, image_size=image_size)
    try:
        resets, infos = zip(*(env.reset(seed=seed + index) for index in range(count)), strict=True)
        action_dim = env.action_space.shape[0]
    finally:
        env.close()
    frames = np.stack([obs["pixels"] for obs in resets]).transpose(0, 3, 1, 2)
    none = np.zeros(0, np.int64)
    return OfflineData(
        frames_chw=np.ascontiguousarray(frames),
        states=np.stack([obs["state"] for obs in resets]).astype(np.float32),
        episode_start=np.arange(count, dtype=np.int64),
        obs_index=none,
        actions=np.zeros((0, action_dim), np.float32),
        rewards=np.zeros(0, np.float32),
        terminals=np.zeros(0, bool),
        timeouts=np.zeros(0, bool),
        physics=np.stack([info["physics"] for info in infos]),
        scene=np.stack([info["scene"] for info in infos]).reshape(count, -1),
    )
