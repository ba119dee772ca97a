"""Cheetah-jump: the S2P paper's zero-shot task on the cheetah physics of the control suite.

The cheetah's physics, initial-state distribution and observations are the suite's
``cheetah/run``; only the reward changes. At every control step the reward is

    r = 1  if  z - z_init >= JUMP_HEIGHT  else  0,

with ``z`` the torso height, read from the ``rootz`` slide joint (the first entry of the
state vector) and ``z_init`` its value once the episode's initial settling is over.
"""

from __future__ import annotations

import numpy as np
from dm_control.rl import control
from dm_control.suite import cheetah

from s2p_gym.tasks import get_task

# Height gain (metres) above the reset height that counts as a jump (paper, appendix).
JUMP_HEIGHT = 0.3
# Index of the torso height (the rootz joint) in the cheetah's flat state vector.
TORSO_HEIGHT_INDEX = 0


def torso_height(physics: cheetah.Physics) -> float:
    """Height of the torso relative to its rest height: the ``rootz`` joint position."""
    return float(physics.named.data.qpos["rootz"][0])


class Jump(cheetah.Cheetah):
    """A cheetah task rewarding the torso for staying ``JUMP_HEIGHT`` above its reset height."""

    def initialize_episode(self, physics: cheetah.Physics) -> None:
        super().initialize_episode(physics)
        self.initial_height = torso_height(physics)

    def jump_height(self, physics: cheetah.Physics) -> float:
        """The torso's height gain since reset, ``z - z_init``."""
        return torso_height(physics) - self.initial_height

    def get_reward(self, physics: cheetah.Physics) -> float:
        return float(self.jump_height(physics) >= JUMP_HEIGHT)


def jump_reward_from_states(next_states: np.ndarray, initial_states: np.ndarray) -> np.ndarray:
    """The reward of the policy steps that end in ``next_states``, from states alone: the
    imagined rollouts of cheetah-run's models carry run rewards, and the jump reward is a
    function of the torso height. A policy step repeats its action, so it earns the
    per-control-step reward once per repeat."""
    gain = next_states[..., TORSO_HEIGHT_INDEX] - initial_states[..., TORSO_HEIGHT_INDEX]
    repeat = get_task("cheetah-jump").action_repeat
    return (repeat * (gain >= JUMP_HEIGHT)).astype(np.float32)


def load(
    time_limit: float = cheetah._DEFAULT_TIME_LIMIT,
    random: np.random.RandomState | int | None = None,
    environment_kwargs: dict | None = None,
) -> control.Environment:
    """Builds the cheetah-jump dm_control environment, as the suite builds ``cheetah/run``."""
    physics = cheetah.Physics.from_xml_string(*cheetah.get_model_and_assets())
    return control.Environment(
        physics, Jump(random=random), time_limit=time_limit, **(environment_kwargs or {})
    )
