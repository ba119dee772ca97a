"""The physics state behind an observed state, for the tasks whose observation determines it.

The oracles of the offline-RL protocol put MuJoCo in a learned model's place: ``s2p-gym augment
--oracle`` renders the imagined states instead of the generator (what the generator's image
errors cost), ``--oracle-dynamics`` steps the imagined transitions instead of the dynamics
ensemble (what the ensemble's errors cost, apart from what the rollout policy's transitions
cost). Both need the physics state (and the scene) of an observed state vector, which exists
for three tasks of the table:

- **reacher-easy**: ``position`` is ``qpos``, ``velocity`` is ``qvel``; the target (the scene)
  is the finger's position, from forward kinematics, plus ``to_target``;
- **cartpole-swingup**: ``position`` is the cart's ``x`` and the pole angle's cosine and sine,
  so ``qpos = (x, atan2(sin, cos))``; ``velocity`` is ``qvel``;
- **ball-in-cup-catch**: ``position`` is ``qpos``, ``velocity`` is ``qvel``.

The other tasks observe orientations or omit the root position (cheetah's ``x``), so their
physics state is not a function of the observation.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

from s2p_gym.envs.pixel_env import S2PPixelEnv
from s2p_gym.models.dynamics import UNCERTAINTY_TYPES, DynamicsPrediction
from s2p_gym.models.images import to_model_images

__all__ = ["ORACLE_TASKS", "OracleDynamics", "OracleRenderer", "physics_from_state"]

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
        return SimpleNamespace(image_size=self.image_size, state_dim=self.state_dim)

    def __call__(self, states: torch.Tensor, previous: torch.Tensor) -> torch.Tensor:
        """States ``(B, ns)`` -> their rendered frames, float32 ``(B, 3, S, S)`` in ``[-1, 1]``."""
        frames = [
            self.env.render_physics_state(*physics_from_state(self.env, state))
            for state in states.detach().cpu().numpy()
        ]
        return to_model_images(np.stack(frames)).to(self.device)


class OracleDynamics:
    """MuJoCo in the dynamics ensemble's place: each imagined step starts the true physics at
    the observed state and applies the action as the pixel env's :meth:`step` does
    (:meth:`~s2p_gym.envs.pixel_env.S2PPixelEnv.step_from_physics_state`), with the interface
    of :meth:`~s2p_gym.models.dynamics.DynamicsEnsemble.predict` on numpy inputs. The
    prediction is exact, so every uncertainty is 0 (no penalty) and ``member`` is -1. For
    :data:`ORACLE_TASKS` only."""

    def __init__(self, task: str) -> None:
        self.env = S2PPixelEnv(task, obs_type="state")
        physics_from_state(self.env, np.zeros(self.env.spec_row.state_dim))  # fails early
        self.config = SimpleNamespace(
            state_dim=self.env.spec_row.state_dim, action_dim=self.env.action_space.shape[0]
        )

    def to(self, device) -> OracleDynamics:
        """MuJoCo runs on the CPU wherever the imagination's tensors live."""
        return self

    def eval(self) -> OracleDynamics:
        """Nothing trains: the imagination's ``.eval()`` is a no-op here."""
        return self

    def predict(
        self, states: np.ndarray, actions: np.ndarray, generator=None
    ) -> DynamicsPrediction:
        """The true next states ``(B, ns)`` and rewards ``(B,)`` of ``states`` under
        ``actions``; ``generator`` is unused (MuJoCo is deterministic)."""
        states, actions = np.asarray(states, np.float64), np.asarray(actions, np.float64)
        if states.ndim != 2 or actions.ndim != 2 or len(states) != len(actions):
            raise ValueError(
                f"Expected states (B, {self.config.state_dim}) and actions "
                f"(B, {self.config.action_dim}), got {states.shape} and {actions.shape}."
            )
        steps = []
        for state, action in zip(states, actions, strict=True):
            physics_state, scene = physics_from_state(self.env, state)
            steps.append(self.env.step_from_physics_state(physics_state, action, scene))
        zeros = np.zeros(len(states), np.float32)
        return DynamicsPrediction(
            next_state=np.stack([state for state, _ in steps]).astype(np.float32),
            reward=np.array([reward for _, reward in steps], np.float32),
            member=np.full(len(states), -1, np.int64),
            uncertainty={kind: zeros for kind in UNCERTAINTY_TYPES},
        )
