"""Pure conversions between dm_control and Gymnasium, kept outside the env class."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from gymnasium import spaces

__all__ = [
    "OBS_TYPES",
    "flatten_state",
    "observation_space_for",
    "validate_action",
    "to_physics_action",
]

# "pixels_state" is the default: the S2P generator and the offline learners need both.
OBS_TYPES = ("pixels_state", "pixels", "state")


def flatten_state(observation: Mapping[str, np.ndarray], layout: tuple[tuple[str, int], ...]):
    """Concatenates a dm_control observation dict into one float32 vector, in ``layout`` order.

    Raises:
        ValueError: if a key is missing or has another size than the layout says.
    """
    parts = []
    for key, size in layout:
        if key not in observation:
            raise ValueError(f"dm_control observation has no {key!r}; it has {list(observation)}.")
        part = np.asarray(observation[key], dtype=np.float32).reshape(-1)
        if part.size != size:
            raise ValueError(f"Observation {key!r} has {part.size} values, expected {size}.")
        parts.append(part)
    return np.concatenate(parts)


def observation_space_for(obs_type: str, image_size: int, state_dim: int) -> spaces.Space:
    """The Gymnasium observation space of an S2P pixel environment."""
    pixels = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
    state = spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)
    if obs_type == "pixels_state":
        return spaces.Dict({"pixels": pixels, "state": state})
    if obs_type == "pixels":
        return pixels
    if obs_type == "state":
        return state
    raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}.")


def validate_action(action, action_dim: int) -> np.ndarray:
    """Checks a policy action and clips it into ``[-1, 1]``.

    Raises:
        ValueError: for a wrong shape or a NaN/inf entry (an out-of-range value is clipped).
    """
    array = np.asarray(action, dtype=np.float64)
    if array.shape != (action_dim,):
        raise ValueError(
            f"Expected an action of shape ({action_dim},), got shape {array.shape}. "
            "Pass one action per step, not a batch; use gym.make_vec for many envs."
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"Action contains NaN or inf: {array}.")
    return np.clip(array, -1.0, 1.0)


def to_physics_action(action: np.ndarray, minimum: np.ndarray, maximum: np.ndarray) -> np.ndarray:
    """Maps an action in ``[-1, 1]`` affinely onto the dm_control actuator bounds."""
    return minimum + (action + 1.0) * 0.5 * (maximum - minimum)
