"""Evaluating a pixel policy on the real environment, with the loader's frame stacking.

The offline data stacks frames ``t-k+1 .. t`` oldest first and, where an episode is younger
than ``k`` steps, repeats its first frame (:meth:`s2p_gym.data.loader.OfflineData.stack_frames`).
:class:`~s2p_gym.envs.wrappers.FrameStacker` does exactly that online, so a policy sees at
evaluation the very stacks it was trained on.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from s2p_gym.envs.wrappers import FrameStacker
from s2p_gym.tasks import TaskSpec, get_task, normalized_score

__all__ = [
    "EVALUATION_SEED_BASE",
    "evaluate_policy",
    "evaluate_state_policy",
    "evaluation_seed",
    "return_statistics",
    "score_of",
]

EVALUATION_SEED_BASE = 1_000_000
"""Episode seeds of evaluations start here: far from the seeds that built the datasets."""


def evaluation_seed(seed: int) -> int:
    """The first episode seed of a run of training seed ``seed``: the same episodes at every
    evaluation of a run (a less noisy curve) and across variants, observations and libraries
    of one seed (a paired comparison)."""
    return EVALUATION_SEED_BASE + 1000 * seed


def _pixels_of(observation: Any) -> np.ndarray:
    return observation["pixels"] if isinstance(observation, dict) else observation


def score_of(task: str | TaskSpec, episode_return: float) -> float | None:
    """The normalised score, or ``None`` for a task without reference scores."""
    spec = get_task(task) if isinstance(task, str) else task
    return normalized_score(spec, episode_return) if spec.has_reference_scores else None


def evaluate_policy(
    policy: Any,
    task: str | TaskSpec,
    episodes: int = 10,
    seed: int = 0,
    frame_stack: int = 3,
    image_size: int = 64,
    env: Any = None,
    max_episode_steps: int | None = None,
) -> dict[str, Any]:
    """Runs ``episodes`` episodes of a pixel policy on the task's real environment.

    Args:
        policy: An object with ``act(stack) -> action`` (every learner of
            :mod:`s2p_gym.offline.algorithms`) or a callable ``stack -> action``; ``stack`` is
            ``(3 * frame_stack, H, W)`` uint8. A policy with a ``reset()`` method (one that
            keeps state along an episode, such as
            :class:`~s2p_gym.offline.latent_features.LatentPolicy`) is reset before each
            episode.
        task: The task (name or spec) whose env is made and whose scores normalise returns.
        episodes: Number of episodes (10 by default).
        seed: Episode ``i`` resets with ``seed + i``.
        frame_stack: Frames per stack; must be the training data's.
        image_size: Side of the rendered frames; must be the training data's.
        env: An environment to use instead of making one (observations: ``{"pixels"}`` dicts
            or plain ``(H, W, 3)`` frames); it is not closed.
        max_episode_steps: Truncate episodes earlier than the task's time limit (tests).

    Returns:
        ``returns`` and ``lengths`` per episode, ``return_mean``/``return_std`` and
        ``normalized_score``/``normalized_std`` (``None`` for a task without reference
        scores); the score of the mean return equals the mean score, the map being affine.
    """
    spec = get_task(task) if isinstance(task, str) else task
    act: Callable[[np.ndarray], np.ndarray] = getattr(policy, "act", policy)
    own_env = env is None
    if own_env:
        import gymnasium as gym

        kwargs = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
        env = gym.make(spec.env_id, obs_type="pixels", image_size=image_size, **kwargs)
    stacker = FrameStacker(frame_stack)
    returns, lengths = [], []
    try:
        for episode in range(episodes):
            observation, _ = env.reset(seed=seed + episode)
            stack = stacker.reset(_pixels_of(observation))
            if hasattr(policy, "reset"):
                policy.reset()
            episode_return, steps, done = 0.0, 0, False
            while not done:
                action = np.asarray(act(stack), dtype=np.float32)
                observation, reward, terminated, truncated, _ = env.step(action)
                episode_return += float(reward)
                steps += 1
                done = bool(terminated or truncated) or (
                    max_episode_steps is not None and steps >= max_episode_steps
                )
                stack = stacker.step(_pixels_of(observation))
            returns.append(episode_return)
            lengths.append(steps)
    finally:
        if own_env:
            env.close()
    return {
        "task": spec.name,
        "episodes": episodes,
        "lengths": lengths,
        **return_statistics(spec, returns),
    }


def return_statistics(spec: TaskSpec, returns: list[float]) -> dict[str, Any]:
    """``returns`` with their mean and std, raw and normalised (``None`` for a task without
    reference scores); the score of the mean return equals the mean score, the map being
    affine."""
    mean, std = float(np.mean(returns)), float(np.std(returns))
    score = score_of(spec, mean)
    scale = None if score is None else 100.0 / (spec.expert_score - spec.random_score)
    return {
        "returns": returns,
        "return_mean": mean,
        "return_std": std,
        "normalized_score": score,
        "normalized_std": None if scale is None else std * scale,
    }


def evaluate_state_policy(
    policy: Any, task: str, episodes: int, seed: int, max_episode_steps: int | None = None
) -> dict[str, Any]:
    """Episodes of ``policy.act(state)`` on the task's real env with state observations:
    ``return_mean``/``return_std`` and the normalised score (as
    :func:`~s2p_gym.offline.evaluation.evaluate_policy` reports them)."""
    import gymnasium as gym

    spec = get_task(task)
    kwargs = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
    env = gym.make(spec.env_id, obs_type="state", **kwargs)
    returns = []
    try:
        for episode in range(episodes):
            state, _ = env.reset(seed=seed + episode)
            total, done = 0.0, False
            while not done:
                state, reward, terminated, truncated, _ = env.step(policy.act(state))
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
    finally:
        env.close()
    return return_statistics(spec, returns)
