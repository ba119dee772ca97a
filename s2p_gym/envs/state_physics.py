"""The physics state behind an observed state, for the tasks whose observation determines it.

The oracle of the offline-RL protocol (``s2p-gym augment --oracle``) renders imagined states
with MuJoCo instead of the generator, which separates what the generator's image errors cost
from what the dynamics model's errors cost. That needs the physics state (and the scene) of an
observed state vector, which exists for three tasks of the table:

- **reacher-easy**: ``position`` is ``qpos``, ``velocity`` is ``qvel``; the target (the scene)
  is the finger's position, from forward kinematics, plus ``to_target``;
- **cartpole-swingup**: ``position`` is the cart's ``x`` and the pole angle's cosine and sine,
  so ``qpos = (x, atan2(sin, cos))``; ``velocity`` is ``qvel``;
- **ball-in-cup-catch**: ``position`` is ``qpos``, ``velocity`` is ``qvel``.

The other tasks observe orientations or omit the root position (cheetah's ``x``), so their
physics state is not a function of the observation.
"""

from __future__ import annotations

import numpy as np
import torch

from s2p_gym.envs.pixel_env import S2PPixelEnv
from s2p_gym.models.images import to_model_images

__all__ = ["ORACLE_TASKS", "OracleRenderer", "physics_from_state"]

ORACLE_TASKS = ("reacher-easy", "cartpole-swingup", "ball-in-cup-catch")
"""The tasks whose observed state determines the physics state (and scene)."""


def physics_from_state(env, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(physics_state, scene)`` of the observed ``state`` of ``env`` (an
    :class:`~s2p_gym.envs.pixel_env.S2PPixelEnv` of one of :data:`ORACLE_TASKS`), as
    ``render_physics_state`` takes them.

    Raises:
        ValueError: the task's observation does not determine its physics state.
    """
    task = env.spec_row.name
    if task not in ORACLE_TASKS:
        raise ValueError(
            f"{task}'s observation does not determine its physics state; the oracle exists "
            f"for {', '.join(ORACLE_TASKS)}."
        )
    state = np.asarray(state, dtype=np.float64)
    if state.shape != (env.spec_row.state_dim,):
        raise ValueError(
            f"Expected a state of shape ({env.spec_row.state_dim},), got {state.shape}."
        )
    physics = env.physics
    size = physics.get_state().shape[0]
    if task == "cartpole-swingup":
        qpos = np.array([state[0], np.arctan2(state[2], state[1])])
        physics_state, scene = np.concatenate([qpos, state[3:5]]), np.zeros(0)
    elif task == "ball-in-cup-catch":
        physics_state, scene = state[:8].copy(), np.zeros(0)
    else:  # reacher-easy: the target lies at the finger plus to_target
        physics_state = np.concatenate([state[:2], state[4:6]])
        with env.at_physics_state(physics_state, env.scene_state()):
            finger = physics.named.data.geom_xpos["finger", :2].copy()
        scene = finger + state[2:4]
    if physics_state.shape[0] != size:  # e.g. actuator activations: none in these tasks
        raise ValueError(
            f"{task}'s physics state has {size} values, expected {len(physics_state)}."
        )
    return physics_state, scene


class OracleRenderer:
    """MuJoCo in the generator's place: renders each imagined state's true frame, with the
    interface of :class:`~s2p_gym.models.inference.FrameRenderer` (the previous frame is not
    needed and ignored). For :data:`ORACLE_TASKS` only."""

    def __init__(self, task: str, image_size: int = 64, device: str | torch.device = "cpu") -> None:
        self.env = S2PPixelEnv(task, image_size=image_size, obs_type="state")
        physics_from_state(self.env, np.zeros(self.env.spec_row.state_dim))  # fails early
        self.image_size, self.state_dim = int(image_size), self.env.spec_row.state_dim
        self.device = torch.device(device)

    @property
    def config(self):
        """The sizes the synthetic env checks a generator's config for."""
        from types import SimpleNamespace

        return SimpleNamespace(image_size=self.image_size, state_dim=self.state_dim)

    def __call__(self, states: torch.Tensor, previous: torch.Tensor) -> torch.Tensor:
        """States ``(B, ns)`` -> their rendered frames, float32 ``(B, 3, S, S)`` in ``[-1, 1]``."""
        frames = [
            self.env.render_physics_state(*physics_from_state(self.env, state))
            for state in states.detach().cpu().numpy()
        ]
        return to_model_images(np.stack(frames)).to(self.device)
