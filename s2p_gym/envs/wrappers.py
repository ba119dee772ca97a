"""Channel-first, frame-stacked pixel observations for learners written for Atari-style input.

The S2P envs return one ``(H, W, 3)`` frame per step (or a ``{"pixels", "state"}`` dict); the
offline data and the learners of :mod:`s2p_gym.offline` see ``(3k, H, W)`` stacks, oldest
frame first, the episode's first frame repeated while the episode is younger than ``k``
steps (:meth:`s2p_gym.data.loader.OfflineData.stack_frames`). :class:`StackedPixels` gives an
env that same observation as a plain ``Box``, so an evaluator of another library (d3rlpy's
``evaluate_qlearning_with_environment``, torchrl's ``GymWrapper``) sees what the policy was
trained on:

>>> env = make_stacked("S2P/CheetahRun-v0", frame_stack=3)      # Box(0, 255, (9, 64, 64))
>>> env = StackedPixels(gym.make("S2P/Synthetic-v0", imagination=imagination))
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["FrameStacker", "StackedPixels", "make_stacked"]


class FrameStacker:
    """Keeps the last ``k`` frames of an episode as one ``(3k, H, W)`` uint8 stack."""

    def __init__(self, frame_stack: int = 3) -> None:
        if frame_stack < 1:
            raise ValueError(f"frame_stack must be >= 1, got {frame_stack}.")
        self.frame_stack = frame_stack
        self._frames: deque[np.ndarray] = deque(maxlen=frame_stack)

    def reset(self, frame: np.ndarray) -> np.ndarray:
        """Starts an episode at ``frame`` ``(H, W, 3)``: the first frame fills the stack."""
        chw = self._channel_first(frame)
        self._frames.clear()
        self._frames.extend([chw] * self.frame_stack)
        return self.stack()

    def step(self, frame: np.ndarray) -> np.ndarray:
        """Pushes the next frame ``(H, W, 3)`` and returns the new stack."""
        if not self._frames:
            raise RuntimeError("Call reset() with the episode's first frame before step().")
        self._frames.append(self._channel_first(frame))
        return self.stack()

    def stack(self) -> np.ndarray:
        """``(3k, H, W)`` uint8, oldest frame first."""
        return np.concatenate(self._frames, axis=0)

    @staticmethod
    def _channel_first(frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[-1] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"Expected a uint8 (H, W, 3) frame, got {frame.dtype} {frame.shape}.")
        return frame.transpose(2, 0, 1)


def _pixel_space(space: spaces.Space) -> spaces.Box:
    """The ``(H, W, 3)`` uint8 frame space of an S2P env's observation space."""
    if isinstance(space, spaces.Dict) and "pixels" in space.spaces:
        space = space["pixels"]
    if (
        not isinstance(space, spaces.Box)
        or space.dtype != np.uint8
        or len(space.shape) != 3
        or space.shape[-1] != 3
    ):
        raise ValueError(
            f"StackedPixels needs (H, W, 3) uint8 frames, got the observation space {space}; "
            "make the env with obs_type='pixels' or 'pixels_state' (not 'state')."
        )
    return space


class StackedPixels(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Observations ``Box(0, 255, (3 * frame_stack, H, W), uint8)``: the last ``frame_stack``
    frames, channel-first, oldest first, the first frame repeated after each reset.

    Wraps any env whose observations are ``(H, W, 3)`` uint8 frames or dicts holding them
    under ``"pixels"`` (the state of a ``pixels_state`` env is dropped; make the env with
    ``obs_type="pixels"`` to skip it). Rewards, episode ends and infos pass unchanged.
    """

    def __init__(self, env: gym.Env, frame_stack: int = 3) -> None:
        if isinstance(frame_stack, bool) or not isinstance(frame_stack, int | np.integer):
            raise ValueError(f"frame_stack must be an int >= 1, got {frame_stack!r}.")
        # Recorded so that env.spec (and gym.make of it) recreates the wrapped env.
        gym.utils.RecordConstructorArgs.__init__(self, frame_stack=frame_stack)
        gym.Wrapper.__init__(self, env)
        height, width, channels = _pixel_space(env.observation_space).shape
        self.frame_stack = int(frame_stack)
        self._stacker = FrameStacker(self.frame_stack)
        self.observation_space = spaces.Box(
            0, 255, (channels * self.frame_stack, height, width), np.uint8
        )

    @staticmethod
    def _frame(observation: Any) -> np.ndarray:
        return observation["pixels"] if isinstance(observation, dict) else observation

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        observation, info = self.env.reset(seed=seed, options=options)
        return self._stacker.reset(self._frame(observation)), info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        return self._stacker.step(self._frame(observation)), reward, terminated, truncated, info


def make_stacked(env_id: str, frame_stack: int = 3, **make_kwargs: Any) -> StackedPixels:
    """``gym.make(env_id, obs_type="pixels", **make_kwargs)`` wrapped in :class:`StackedPixels`.

    Any S2P id works, the synthetic env's included (pass its ``imagination=`` or
    ``dynamics=``/``generator=``/``dataset=``); ``obs_type`` may be overridden.
    """

    make_kwargs.setdefault("obs_type", "pixels")
    return StackedPixels(gym.make(env_id, **make_kwargs), frame_stack)
