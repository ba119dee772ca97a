"""The real pixel environments of the S2P tasks, on the DeepMind Control Suite."""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym
import numpy as np
from dm_control import suite  # s2p_gym.envs chose the headless GL backend before this import.
from dm_control.mujoco import Camera
from gymnasium import spaces

from s2p_gym.envs.conversions import (
    OBS_TYPES,
    flatten_state,
    observation_space_for,
    to_physics_action,
    validate_action,
)
from s2p_gym.envs.render_contexts import RenderContextLease, model_key
from s2p_gym.envs.reward_terms import REWARD_TERMS
from s2p_gym.rendering import HeadlessRenderingError, render_failure_message, scene_callback_for
from s2p_gym.tasks import TaskSpec, get_task

__all__ = ["S2PPixelEnv", "load_dm_control_env"]

# The task seed drawn from ``np_random`` at each reset; RandomState takes seeds below 2**32.
_TASK_SEED_BOUND = 2**32 - 1


def load_dm_control_env(spec: TaskSpec, random: int | None = None):
    """Builds the dm_control environment of a task, without a time limit of its own.

    The Gymnasium ``TimeLimit`` (``max_episode_steps`` of the registration) truncates instead,
    so dm_control never ends or silently resets an episode on its own.
    """
    task_kwargs = {"random": random, "time_limit": float("inf")}
    if spec.loader is None:
        return suite.load(spec.domain, spec.task, task_kwargs=task_kwargs)
    module_name, function_name = spec.loader.split(":")
    loader = getattr(importlib.import_module(module_name), function_name)
    return loader(**task_kwargs)


class S2PPixelEnv(gym.Env):
    """A DeepMind Control Suite task seen through pixels and state, as in the S2P paper.

    ``gym.make("S2P/CheetahRun-v0")`` (after ``import s2p_gym``) makes one; every id is a row of
    :data:`s2p_gym.tasks.TASKS`, which gives the action repeat, the episode length, the state
    layout, the camera and the reference scores.

    ## Observation space

    With ``obs_type="pixels_state"`` (default) a ``Dict``:

    - ``"pixels"``: ``Box(0, 255, (image_size, image_size, 3), uint8)``, the frame from the
      task's camera after the step;
    - ``"state"``: ``Box(-inf, inf, (state_dim,), float32)``, the dm_control observation
      flattened in the order of the task's ``state_layout`` (cheetah: 8 positions then
      9 velocities; walker: 14 orientations, height, 9 velocities; ball-in-cup: 4 positions,
      4 velocities; cartpole: 3 positions, 2 velocities; reacher: 2 positions, 2 to-target,
      2 velocities; finger: 4 positions, 3 velocities, 2 touch).

    ``obs_type="pixels"`` or ``"state"`` returns that entry alone; ``"state"`` renders nothing,
    which makes state-only training (the behaviour policies) as fast as the physics.

    ## Action space

    ``Box(-1, 1, (action_dim,), float32)``, mapped affinely onto the actuator bounds (which are
    ``[-1, 1]`` for every task of the table). Out-of-range actions are clipped; a wrong shape or
    a NaN raises ``ValueError``.

    ## Rewards and episodes

    Each step repeats the action ``action_repeat`` times and returns the sum of the suite's
    rewards (cheetah-jump: 1 per physics step with the torso 0.3 m above its reset height).
    Episodes are truncated after the table's ``episode_steps`` policy steps (the suite's
    1000 physics steps); ``terminated`` is True only if the task itself ends the episode,
    which none of the table's tasks do in normal operation.

    ## Info

    - ``"physics"``: ``physics.get_state()`` after the step (qpos, qvel, act; float64);
    - ``"scene"``: the model fields the task randomised at reset (reacher: target x, y;
      empty for the other tasks). With ``"physics"`` they render the frame again exactly:
      ``env.unwrapped.render_physics_state(info["physics"], info["scene"])``;
    - ``"reward_terms"``: the named terms the suite's reward is built from (walker: standing,
      upright, move; cartpole: upright, centered, small control, small velocity; others a single
      quantity such as the cheetah's speed), read after the last physics step.

    ## Arguments

    - ``task``: a task name of the table (``"cheetah-run"``); the registered ids set it.
    - ``image_size``: side of the square frames (64 default; 84 and 128 as in V-D4RL/the paper).
    - ``obs_type``: ``"pixels_state"``, ``"pixels"`` or ``"state"``.
    - ``render_mode``: ``None`` or ``"rgb_array"`` (``render()`` returns the current frame).
    - ``render_quality``: ``"fast"`` (default: no shadow map and no floor reflection, the two
      passes that dominate software rendering) or ``"suite"`` (the control suite's look).
    - ``action_repeat``, ``camera_id``: override the table (for experiments only; datasets
      record the values they were built with).

    Seeding is only through ``reset(seed=...)``: the same seed and actions give the same bytes.

    ## Version history

    - v0: first release (dm_control 1.0.52, MuJoCo 4.0.1: the exact versions pyproject.toml pins).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        task: str,
        image_size: int = 64,
        obs_type: str = "pixels_state",
        render_mode: str | None = None,
        render_quality: str = "fast",
        action_repeat: int | None = None,
        camera_id: int | None = None,
    ) -> None:
        self.spec_row = get_task(task)
        if obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}.")
        if not isinstance(image_size, int | np.integer) or not 16 <= image_size <= 1024:
            raise ValueError(f"image_size must be an int in [16, 1024], got {image_size!r}.")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}.")
        self.image_size = int(image_size)
        self.obs_type = obs_type
        self.render_mode = render_mode
        self.render_quality = render_quality
        self._scene_callback = scene_callback_for(render_quality)
        self.action_repeat = int(action_repeat or self.spec_row.action_repeat)
        if self.action_repeat < 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat!r}.")
        self.camera_id = self.spec_row.camera_id if camera_id is None else int(camera_id)

        self._dm_env = load_dm_control_env(self.spec_row, random=0)
        self._physics = self._dm_env.physics
        # Some tasks change the model once at their first reset (finger-spin hides two sites);
        # resetting here makes frames re-rendered in a never-reset env, such as a dataset's
        # recover_environment(), equal to the recorded ones. Episodes still need reset().
        self._dm_env.reset()
        # Taken before an episode changes the model, so that envs of one task share one
        # rendering context (render_contexts); an env that is not made to draw takes it at
        # its first frame, if it ever draws (the oracle's and the body maps' state envs).
        renders = obs_type != "state" or render_mode is not None
        self._model_key = model_key(self._physics) if renders else None
        self._context_lease: RenderContextLease | None = None
        action_spec = self._dm_env.action_spec()
        self._action_minimum = np.asarray(action_spec.minimum, dtype=np.float64)
        self._action_maximum = np.asarray(action_spec.maximum, dtype=np.float64)
        self._reward_terms = REWARD_TERMS.get(self.spec_row.name)

        self.action_space = spaces.Box(-1.0, 1.0, action_spec.shape, np.float32)
        self.observation_space = observation_space_for(
            obs_type, self.image_size, self.spec_row.state_dim
        )
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / self.agent_dt))}
        self._frame: np.ndarray | None = None
        self._camera: Camera | None = None
        self._needs_reset = True

    # -- Gymnasium API -------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # The suite's initial-state sampler draws from the task's RandomState; reseeding it
        # from np_random makes the whole episode a function of the reset seed.
        self._dm_env.task.random.seed(int(self.np_random.integers(_TASK_SEED_BOUND)))
        timestep = self._dm_env.reset()
        self._needs_reset = False
        return self._observe(timestep.observation), self._info()

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("Call reset() before step(), and again after an episode ends.")
        action = validate_action(action, self.action_space.shape[0])
        physics_action = to_physics_action(action, self._action_minimum, self._action_maximum)
        reward = 0.0
        terminated = False
        for _ in range(self.action_repeat):
            timestep = self._dm_env.step(physics_action)
            reward += timestep.reward or 0.0
            if timestep.last():
                # Without a dm_control time limit, only the task (or a physics error) ends it.
                terminated = True
                self._needs_reset = True
                break
        observation = self._observe(timestep.observation)
        return observation, float(reward), terminated, False, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode='rgb_array'; returning None.")
            return None
        if self._frame is None:
            self._frame = self._render_frame()
        return self._frame

    def close(self) -> None:
        # Frees the OpenGL context now rather than at interpreter exit, where EGL may be gone.
        self._camera = None
        lease = getattr(self, "_context_lease", None)
        if lease is not None:
            lease.release()  # a lent context outlives this env
        physics = getattr(self, "_physics", None)
        if physics is not None:
            physics.free()
            self._physics = None

    # -- Re-rendering stored states ---------------------------------------------------------

    @property
    def agent_dt(self) -> float:
        """Simulated seconds per step of this env: the control timestep times the action
        repeat."""
        return float(self._dm_env.control_timestep() * self.action_repeat)

    @property
    def physics(self):
        """The dm_control ``Physics`` (read it; changing it desynchronises the episode)."""
        return self._physics

    def scene_state(self) -> np.ndarray:
        """The values of the task's ``scene_fields`` (float64, possibly empty)."""
        model = self._physics.named.model
        return np.array(
            [getattr(model, field)[name, column] for field, name, column in self._scene_fields],
            dtype=np.float64,
        )

    def render_physics_state(
        self, physics_state: np.ndarray, scene: np.ndarray | None = None
    ) -> np.ndarray:
        """Renders the frame of a stored ``info["physics"]`` (and ``info["scene"]``).

        The episode in progress is left exactly as it was.
        """
        with self._at_physics_state(physics_state, scene):
            return self._render_frame()

    def at_physics_state(self, physics_state: np.ndarray, scene: np.ndarray | None = None):
        """A context in which the live physics holds a stored ``info["physics"]`` (and
        ``info["scene"]``), derived quantities included; on exit the episode in progress
        continues exactly as it was."""
        return self._at_physics_state(physics_state, scene)

    def state_from_physics(
        self, physics_state: np.ndarray, scene: np.ndarray | None = None
    ) -> np.ndarray:
        """The flat state vector of a stored physics state (same layout as the observation).

        Exact for every task but finger-spin's two ``touch`` entries: MuJoCo computes touch
        sensors inside the physics step, from the state *before* integration, so they cannot
        be recomputed from the state after it.
        """
        with self._at_physics_state(physics_state, scene):
            observation = self._dm_env.task.get_observation(self._physics)
        return flatten_state(observation, self.spec_row.state_layout)

    def step_from_physics_state(
        self, physics_state: np.ndarray, action: np.ndarray, scene: np.ndarray | None = None
    ) -> tuple[np.ndarray, float]:
        """The flat state and the reward one :meth:`step` after a stored physics state (and
        scene) under ``action`` (in ``[-1, 1]``): the same control steps and summed reward,
        without an episode (no termination or time limit is checked). The episode in progress
        is left exactly as it was."""
        action = validate_action(action, self.action_space.shape[0])
        physics_action = to_physics_action(action, self._action_minimum, self._action_maximum)
        task, physics = self._dm_env.task, self._physics
        # dm_control's control step is n physics steps; the environment keeps n private
        sub_steps = round(self._dm_env.control_timestep() / physics.timestep())
        reward = 0.0
        with self._at_physics_state(physics_state, scene):
            for _ in range(self.action_repeat):
                task.before_step(physics_action, physics)
                physics.step(sub_steps)
                task.after_step(physics)
                reward += task.get_reward(physics) or 0.0
            state = flatten_state(task.get_observation(physics), self.spec_row.state_layout)
        return state, float(reward)

    # -- internals ------------------------------------------------------------------------

    @property
    def _scene_fields(self) -> tuple[tuple[str, str, str], ...]:
        return self.spec_row.scene_fields

    def _set_scene(self, scene: np.ndarray) -> None:
        model = self._physics.named.model
        for value, (field, name, column) in zip(scene, self._scene_fields, strict=True):
            getattr(model, field)[name, column] = value

    def _at_physics_state(self, physics_state, scene):
        physics_state = np.asarray(physics_state, dtype=np.float64)
        expected = self._physics.get_state().shape
        if physics_state.shape != expected:
            raise ValueError(
                f"{self.spec_row.name} expects a physics state of shape {expected} (one step's "
                f"info['physics']), got shape {physics_state.shape}."
            )
        if not np.all(np.isfinite(physics_state)):
            raise ValueError("The physics state contains NaN or inf.")
        scene = np.zeros(0) if scene is None else np.asarray(scene, dtype=np.float64)
        if scene.shape != (len(self._scene_fields),):
            raise ValueError(
                f"{self.spec_row.name} expects a scene of shape ({len(self._scene_fields)},) "
                f"({self._scene_fields}), got shape {scene.shape}; pass info['scene']."
            )
        return _PhysicsStateContext(self, physics_state, scene)

    def _observe(self, dm_observation):
        self._frame = None
        state = None
        if self.obs_type != "pixels":
            state = flatten_state(dm_observation, self.spec_row.state_layout)
        if self.obs_type == "state":
            return state
        self._frame = self._render_frame()
        if self.obs_type == "pixels":
            return self._frame
        return {"pixels": self._frame, "state": state}

    def _render_frame(self) -> np.ndarray:
        try:
            if self._camera is None:
                if self._context_lease is None or not self._context_lease.active:
                    key = self._model_key or model_key(self._physics)
                    self._context_lease = RenderContextLease(self._physics, key)
                # One camera for the env's life: Physics.render builds one (and allocates its
                # scene) per frame, which costs as much as drawing a small frame.
                self._camera = Camera(
                    self._physics,
                    height=self.image_size,
                    width=self.image_size,
                    camera_id=self.camera_id,
                    scene_callback=self._scene_callback,
                )
            frame = self._camera.render()
        except HeadlessRenderingError:
            raise
        except Exception as error:  # MuJoCo/PyOpenGL raise many types on a missing GL.
            if type(error).__name__ in {"ValueError", "IndexError", "KeyError"}:
                raise
            raise HeadlessRenderingError(render_failure_message(error)) from error
        # dm_control returns a flipped view of a buffer that the next render overwrites.
        return np.array(frame, dtype=np.uint8, copy=True)

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = {
            "physics": self._physics.get_state().copy(),
            "scene": self.scene_state(),
        }
        if self._reward_terms is not None:
            info["reward_terms"] = self._reward_terms(self._physics, self._dm_env.task)
        return info


class _PhysicsStateContext:
    """Puts a stored physics state (and scene) into the live physics, then restores it."""

    def __init__(self, env: S2PPixelEnv, physics_state: np.ndarray, scene: np.ndarray) -> None:
        self._env = env
        self._physics_state = physics_state
        self._scene = scene

    def __enter__(self) -> None:
        physics = self._env.physics
        self._saved_state = physics.get_state().copy()
        self._saved_scene = self._env.scene_state()
        self._env._set_scene(self._scene)
        physics.set_state(self._physics_state)
        physics.forward()

    def __exit__(self, *exc_info) -> None:
        physics = self._env.physics
        self._env._set_scene(self._saved_scene)
        physics.set_state(self._saved_state)
        # mj_forward recomputes the derived quantities only; the warm start that the next
        # mj_step reads is written by mj_step alone, so the episode continues bit for bit.
        physics.forward()
