"""The synthetic environment: a learned dynamics ensemble paired with the S2P generator.

:class:`Imagination` holds the models and the start data and steps a batch of imagined
states on tensors; :class:`SyntheticEnv` (one env, ``gym.make("S2P/Synthetic-v0", ...)``) and
:class:`SyntheticVectorEnv` (many at once, ``gym.make_vec("S2P/Synthetic-v0", num_envs=...,
vectorization_mode="vector_entry_point", ...)``) are thin Gymnasium views over it.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import VectorEnv
from gymnasium.vector.utils import batch_space

from s2p_gym.envs.conversions import OBS_TYPES, observation_space_for, validate_action
from s2p_gym.tasks import TaskSpec, get_task

try:
    from gymnasium.vector import AutoresetMode

    _NEXT_STEP_AUTORESET = AutoresetMode.NEXT_STEP
except ImportError:  # gymnasium 1.0 (which d3rlpy pins) knows next-step autoreset only
    _NEXT_STEP_AUTORESET = "next_step"

__all__ = ["Imagination", "SyntheticEnv", "SyntheticVectorEnv", "RewardFunction"]

# (next states (B, ns), the states each imagined episode's source episode began with (B, ns))
# -> rewards (B,): recomputes the reward from states, for the zero-shot tasks.
RewardFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Imagination:
    """Steps imagined transitions: ``s' ~ ensemble(s, a)``, then ``I' = G(s', I)`` unless
    ``states_only``.

    A generator with floor maps (``GeneratorConfig.floor_maps``) also needs the tracking
    camera, which the state omits: each rollout carries its root's world x, read from the
    start frame's stored physics state (:meth:`start_root_x`) and integrated from the
    imagined root velocity at every step (:class:`~s2p_gym.models.floor.FloorCamera`). It
    never enters the observation.

    Args:
        dynamics: a :class:`~s2p_gym.models.dynamics.DynamicsEnsemble` or its checkpoint folder;
            None: the zoo's ensemble of ``task`` (:mod:`s2p_gym.zoo`), or of the task it
            takes its models from (cheetah-jump: cheetah-run's; ``TaskSpec.models_from``).
        generator: an :class:`~s2p_gym.models.generator.S2PGenerator` or its checkpoint folder;
            None: the zoo's generator of ``task``; an
            :class:`~s2p_gym.envs.state_physics.OracleRenderer` renders the imagined states
            with MuJoCo instead (the oracle).
        dataset: the start distribution: an s2p Minari dataset id or an
            :class:`~s2p_gym.data.loader.OfflineData` with frames; None: ``reset_starts``
            resets of the real env (:mod:`s2p_gym.envs.reset_starts`).
        task: task name; read from the dataset id when omitted (needed without a dataset id).
        penalty: lambda of ``r - lambda * u``; None takes the task's (paper: 2, finger-spin 1).
        uncertainty: ``max_var``, ``ens_var`` or ``average``.
        start_frames: indices of the dataset frames episodes may start from (default: all).
        reward_fn: recomputes rewards from states (zero-shot tasks) instead of the ensemble's
            reward head; the penalty still applies. None: the task's ``state_reward`` if it
            has one (cheetah-jump's jump reward), else the ensemble's.
        precision, compile: generator speed-ups, see :mod:`s2p_gym.models.inference`.
        device: torch device of both models (``"auto"``: CUDA when present).
        reset_starts: real resets rendered as the start distribution when ``dataset`` is None.
        states_only: draw no frames: only the ensemble runs (``generator`` must be None and
            no generator is loaded), ``dataset`` may store states only, and the frame and
            pixel entries of :meth:`start` and :meth:`step` are None. Model-based
            augmentation for a state-based learner (``s2p-gym augment --states-only``) reads
            no picture, so it needs neither the generator nor the dataset's frames.
    """

    def __init__(
        self,
        dynamics=None,
        generator=None,
        dataset=None,
        task: str | None = None,
        penalty: float | None = None,
        uncertainty: str = "max_var",
        start_frames: np.ndarray | None = None,
        reward_fn: RewardFunction | None = None,
        precision: str = "fp32",
        compile: bool = False,
        device: str = "auto",
        reset_starts: int = 256,
        states_only: bool = False,
    ) -> None:
        from s2p_gym.devices import resolve_device
        from s2p_gym.models.dynamics import UNCERTAINTY_TYPES
        from s2p_gym.models.inference import FrameRenderer

        if uncertainty not in UNCERTAINTY_TYPES:
            raise ValueError(
                f"uncertainty must be one of {UNCERTAINTY_TYPES}, got {uncertainty!r}."
            )
        from s2p_gym.envs.state_physics import OracleRenderer

        if states_only and generator is not None:
            raise ValueError(
                "A states-only imagination draws no frames: pass generator=None, or "
                "states_only=False to render the imagined states."
            )
        self.device = resolve_device(device)
        self.task = _task_of(dataset, task)
        self.states_only = bool(states_only)
        dynamics, generator = self._models(dynamics, generator)
        # None: states only (no frames), the oracle (it draws its own floor), or a generator
        # without floor maps
        self.floor = getattr(generator, "floor", None)
        # states only: real resets are still drawn by the env, at its default size
        image_size = 64 if generator is None else generator.config.image_size
        dataset = self._start_data(dataset, image_size, reset_starts)
        self._check_sizes(dynamics, generator, dataset, self.task)
        self.dynamics = dynamics.to(self.device).eval()
        if generator is None:
            self.renderer = None
        elif isinstance(generator, OracleRenderer):  # MuJoCo draws the imagined states
            generator.device = self.device  # its frames join the imagination's tensors
            self.renderer = generator
        else:
            self.renderer = FrameRenderer(generator.to(self.device), precision, compile)
        self.data = dataset
        self.uncertainty = uncertainty
        self.penalty = self.task.uncertainty_penalty if penalty is None else float(penalty)
        if not np.isfinite(self.penalty) or self.penalty < 0:
            raise ValueError(f"penalty must be a finite number >= 0, got {penalty!r}.")
        self.reward_fn = self.task.state_reward_function() if reward_fn is None else reward_fn
        if start_frames is None:
            start_frames = np.arange(len(dataset.states))
        start_frames = np.asarray(start_frames, dtype=np.int64)
        if start_frames.ndim != 1 or len(start_frames) == 0:
            raise ValueError("start_frames must be a non-empty 1-D array of frame indices.")
        if start_frames.min() < 0 or start_frames.max() >= len(dataset.states):
            raise ValueError(f"start_frames must lie in [0, {len(dataset.states)}).")
        self.start_frames = start_frames

    def _models(self, dynamics, generator):
        """The two models, loaded from their folders or, where None, from the zoo (no
        generator when states only)."""
        from s2p_gym.models.dynamics import DynamicsEnsemble
        from s2p_gym.models.generator import S2PGenerator

        if dynamics is None or (generator is None and not self.states_only):
            from s2p_gym import zoo

            entry = zoo.entry(self.task.model_task)
            dynamics = entry.load_dynamics(self.device) if dynamics is None else dynamics
            if generator is None and not self.states_only:
                generator = entry.load_generator(self.device)
        if isinstance(dynamics, str | os.PathLike):
            dynamics = DynamicsEnsemble.load(dynamics, device=self.device)
        if isinstance(generator, str | os.PathLike):
            generator = S2PGenerator.load(generator, device=self.device)
        return dynamics, generator

    def _start_data(self, dataset, image_size: int, reset_count: int):
        from s2p_gym.data.loader import OfflineData, load_offline_data
        from s2p_gym.envs.reset_starts import reset_starts

        if dataset is None:
            dataset = reset_starts(self.task.name, image_size, reset_count)
        elif isinstance(dataset, str):
            dataset = load_offline_data(dataset, with_physics=self.floor is not None)
        elif not isinstance(dataset, OfflineData):
            raise ValueError(
                f"dataset must be a Minari dataset id, an OfflineData or None (the real env's "
                f"resets), got {type(dataset)}."
            )
        if dataset.frames_chw is None and not self.states_only:
            raise ValueError(
                "The start dataset stores states only; an imagination that draws frames needs "
                "them (pass states_only=True to imagine states alone)."
            )
        if self.floor is not None and dataset.physics is None:
            raise ValueError(
                "The generator draws the floor from the camera, which starts from the start "
                "frames' physics states: pass a dataset id, or OfflineData read with_physics."
            )
        return dataset

    @staticmethod
    def _check_sizes(dynamics, generator, data, task: TaskSpec) -> None:
        state_dim = data.states.shape[1]
        sizes = (dynamics.config.state_dim, task.state_dim)
        if generator is not None:
            sizes += (generator.config.state_dim,)
        if any(size != state_dim for size in sizes):
            drawn = "" if generator is None else f", generator {generator.config.state_dim}"
            raise ValueError(
                f"State sizes differ: dataset {state_dim}, task {task.name} {task.state_dim}, "
                f"dynamics {dynamics.config.state_dim}{drawn}."
            )
        if dynamics.config.action_dim != data.actions.shape[1]:
            raise ValueError(
                f"The dynamics take {dynamics.config.action_dim} actions, the dataset has "
                f"{data.actions.shape[1]}."
            )
        if generator is not None and generator.config.image_size != data.frames_chw.shape[-1]:
            raise ValueError(
                f"The generator draws {generator.config.image_size} px frames, the dataset "
                f"holds {data.frames_chw.shape[-1]} px; resize the data (OfflineData.resized)."
            )

    @property
    def state_dim(self) -> int:
        """Size of the state vector."""
        return self.data.states.shape[1]

    @property
    def action_dim(self) -> int:
        """Size of the action vector."""
        return self.data.actions.shape[1]

    @property
    def image_size(self) -> int | None:
        """Side of the frames (None when states only)."""
        return None if self.renderer is None else self.renderer.image_size

    def start(self, rng: np.random.Generator, count: int, frames: np.ndarray | None = None):
        """Draws ``count`` start frames (or takes ``frames``).

        Returns ``(frame index, state (count, ns), initial state of the source episode,
        previous frame tensor (count, 3, S, S) in [-1, 1], pixels uint8 (count, S, S, 3))``;
        the last two are None when states only.
        """
        import torch

        if frames is None:
            frames = self.start_frames[rng.integers(0, len(self.start_frames), count)]
        states = self.data.states[frames]  # fancy indexing copies: callers may write
        initial = self.data.states[self.data.episode_start[frames]]
        if self.renderer is None:
            return frames, states, initial, None, None
        chw = torch.from_numpy(self.data.frames_chw[frames]).to(self.device)
        previous = chw.float().div_(127.5).sub_(1.0)
        return frames, states, initial, previous, self.data.frames[frames]

    def start_root_x(self, frames: np.ndarray) -> np.ndarray | None:
        """The root's world x ``(count,)`` at the start ``frames`` (of :meth:`start`), what
        :meth:`step` tracks the camera by; None when the generator has no floor maps."""
        if self.floor is None:
            return None
        return self.floor.root_x(self.data.physics[frames])

    def step(
        self,
        states: np.ndarray,
        initial_states: np.ndarray,
        previous,
        actions: np.ndarray,
        rng: np.random.Generator,
        root_x: np.ndarray | None = None,
    ) -> dict[str, Any]:
        """One imagined step of a batch; actions must be validated (B, na) in [-1, 1]; with
        floor maps, ``root_x`` (B,) is the rollouts' root x (:meth:`start_root_x`, then the
        previous step's).

        Returns a dict: ``state`` (B, ns), ``frame`` (tensor, the next conditioning image),
        ``pixels`` uint8 (B, S, S, 3), ``reward`` (penalised), ``raw_reward``,
        ``uncertainty``, ``member``, ``root_x`` (B,); ``frame`` and ``pixels`` are None when
        states only, ``root_x`` without floor maps.
        """
        import torch

        from s2p_gym.models.images import to_uint8_images

        prediction = self.dynamics.predict(states, actions.astype(np.float32), rng)
        next_states = np.asarray(prediction.next_state, dtype=np.float32)
        if self.reward_fn is None:
            raw_reward = np.asarray(prediction.reward, dtype=np.float32)
        else:
            raw_reward = np.asarray(self.reward_fn(next_states, initial_states), np.float32)
        uncertainty = np.asarray(prediction.uncertainty[self.uncertainty], dtype=np.float32)
        frame = pixels = next_root_x = None
        if self.floor is not None:
            if root_x is None:
                raise ValueError(
                    "The generator draws the floor from the camera: pass root_x "
                    "(Imagination.start_root_x of the start frames, then each step's)."
                )
            next_root_x = self.floor.advance(root_x, states, next_states)
            camera = torch.from_numpy(self.floor.camera(next_states, next_root_x))
            next_state_tensor = torch.from_numpy(next_states).to(self.device)
            frame = self.renderer(next_state_tensor, previous, camera.to(self.device))
            pixels = to_uint8_images(frame)
        elif self.renderer is not None:
            frame = self.renderer(torch.from_numpy(next_states).to(self.device), previous)
            pixels = to_uint8_images(frame)
        return {
            "root_x": next_root_x,
            "state": next_states,
            "frame": frame,
            "pixels": pixels,
            "reward": raw_reward - self.penalty * uncertainty,
            "raw_reward": raw_reward,
            "uncertainty": uncertainty,
            "member": np.asarray(prediction.member, dtype=np.int64),
        }


def _spaces(imagination: Imagination, obs_type: str):
    if obs_type not in OBS_TYPES:
        raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}.")
    if imagination.states_only and obs_type != "state":
        raise ValueError(
            f"A states-only imagination draws no frames: pass obs_type='state', not "
            f"{obs_type!r}, or an imagination with a generator."
        )
    # a states-only imagination has no image size, which only the pixel spaces read
    size = imagination.image_size or 1
    observation = observation_space_for(obs_type, size, imagination.state_dim)
    action = spaces.Box(-1.0, 1.0, (imagination.action_dim,), np.float32)
    return observation, action


def _observations(obs_type: str, pixels: np.ndarray, states: np.ndarray):
    if obs_type == "pixels":
        return pixels
    if obs_type == "state":
        return states
    return {"pixels": pixels, "state": states}


def _first(pixels: np.ndarray | None) -> np.ndarray | None:
    """The one env's frame of a batch of one (None: a states-only imagination)."""
    return None if pixels is None else pixels[0]


def _check_limits(horizon: int | None, threshold: float | None, task: TaskSpec) -> int:
    horizon = task.episode_steps if horizon is None else horizon
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise ValueError(f"horizon must be an int >= 1, got {horizon!r}.")
    if threshold is not None and not np.isfinite(threshold):
        raise ValueError(f"uncertainty_threshold must be finite or None, got {threshold!r}.")
    return int(horizon)


def _task_of(dataset, task: str | None) -> TaskSpec:
    from s2p_gym.data.build import task_of_dataset

    if task is not None:
        return get_task(task)
    if isinstance(dataset, str):
        return task_of_dataset(dataset)
    raise ValueError("Pass task=... when the start data is not a dataset id.")


class SyntheticEnv(gym.Env):
    """An imagined S2P environment: the real env's spaces, with learned dynamics and pixels.

    ``gym.make("S2P/ReacherEasy-Synthetic-v0")``: the zoo's models of the task, started from
    the real env's resets (one id per task of the zoo, :mod:`s2p_gym.zoo`). Every part can be
    overridden: ``gym.make("S2P/Synthetic-v0", dynamics="runs/dynamics/x",
    generator="runs/generator/x", dataset="s2p/reacher-easy-random")``.

    ## Observation and action spaces

    Those of the real env of the task (``S2PPixelEnv`` with the same ``obs_type`` and the
    generator's image size): by default ``Dict(pixels uint8 (S, S, 3), state float32 (ns,))``
    and actions ``Box(-1, 1, (na,))``, so a policy moves between real and imagined envs
    unchanged.

    ## Dynamics

    ``reset`` draws a start frame ``(I_0, s_0)`` of the dataset (or of the real resets).
    ``step(a)`` picks one ensemble member at random, takes its mean next state and reward
    ``r``, computes the uncertainty ``u`` of the whole ensemble and renders ``I' = G(s', I)``
    from the previous (unrounded) frame.

    ## Rewards

    ``r - lambda * u`` (MOPO's penalised reward); ``info`` holds ``raw_reward`` ``r``,
    ``uncertainty`` ``u`` and ``member``.

    ## Episode end

    Never terminated (the DMC tasks have no terminal states); truncated after ``horizon``
    steps (default: the task's episode length) or when ``u`` exceeds
    ``uncertainty_threshold``.

    ## Arguments

    ``dynamics``, ``generator``, ``dataset``, ``task``, ``penalty``, ``uncertainty``,
    ``start_frames``, ``reward_fn``, ``precision``, ``compile``, ``device``, ``reset_starts``,
    ``states_only``: see :class:`Imagination` (or pass ``imagination=`` to share loaded models
    between envs); ``obs_type`` (``pixels_state``, ``pixels``, ``state``; a states-only
    imagination takes ``state`` alone), ``horizon``, ``uncertainty_threshold``.

    ## Version history

    - v0: first release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        dynamics=None,
        generator=None,
        dataset=None,
        obs_type: str = "pixels_state",
        horizon: int | None = None,
        uncertainty_threshold: float | None = None,
        render_mode: str | None = None,
        imagination: Imagination | None = None,
        **imagination_kwargs: Any,
    ) -> None:
        if imagination is None:
            imagination = Imagination(dynamics, generator, dataset, **imagination_kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}.")
        self.imagination = imagination
        self.obs_type = obs_type
        self.render_mode = render_mode
        self.horizon = _check_limits(horizon, uncertainty_threshold, imagination.task)
        self.uncertainty_threshold = uncertainty_threshold
        self.observation_space, self.action_space = _spaces(imagination, obs_type)
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        frame = None if not options or "start_frame" not in options else options["start_frame"]
        frames = None if frame is None else np.array([frame], dtype=np.int64)
        start = self.imagination.start(self.np_random, 1, frames)
        self._source, self._state, self._initial, self._frame, self._pixels = start
        self._root_x = self.imagination.start_root_x(self._source)
        self._steps, self._needs_reset = 0, False
        info = {"start_frame": int(self._source[0])}
        return _observations(self.obs_type, _first(self._pixels), self._state[0]), info

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("Call reset() before step() (and after an episode ends).")
        action = validate_action(action, self.action_space.shape[0])[None]
        result = self.imagination.step(
            self._state, self._initial, self._frame, action, self.np_random, self._root_x
        )
        self._state, self._frame, self._pixels = result["state"], result["frame"], result["pixels"]
        self._root_x = result["root_x"]
        self._steps += 1
        uncertainty = float(result["uncertainty"][0])
        too_uncertain = (
            self.uncertainty_threshold is not None and uncertainty > self.uncertainty_threshold
        )
        truncated = self._steps >= self.horizon or too_uncertain
        self._needs_reset = truncated
        info = {
            "raw_reward": float(result["raw_reward"][0]),
            "uncertainty": uncertainty,
            "member": int(result["member"][0]),
        }
        observation = _observations(self.obs_type, _first(self._pixels), self._state[0])
        return observation, float(result["reward"][0]), False, truncated, info

    def render(self) -> np.ndarray | None:
        """The current imagined frame (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array" or self._needs_reset and not hasattr(self, "_pixels"):
            return None
        return None if self._pixels is None else self._pixels[0].copy()


class SyntheticVectorEnv(VectorEnv):
    """``num_envs`` imagined environments stepped as one batch (the fast path).

    Same arguments as :class:`SyntheticEnv` plus ``num_envs``. Gymnasium's next-step
    autoreset: the step after an env's episode ends resets it (its action is ignored, reward
    0). ``infos`` holds arrays ``raw_reward``, ``uncertainty``, ``member`` (and their ``_``
    masks); ``start_frame`` after resets.
    """

    metadata = {"autoreset_mode": _NEXT_STEP_AUTORESET, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        dynamics=None,
        generator=None,
        dataset=None,
        obs_type: str = "pixels_state",
        horizon: int | None = None,
        uncertainty_threshold: float | None = None,
        imagination: Imagination | None = None,
        **imagination_kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer):
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}.")
        if num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}.")
        if imagination is None:
            imagination = Imagination(dynamics, generator, dataset, **imagination_kwargs)
        self.imagination = imagination
        self.num_envs = int(num_envs)
        self.obs_type = obs_type
        self.horizon = _check_limits(horizon, uncertainty_threshold, imagination.task)
        self.uncertainty_threshold = uncertainty_threshold
        self.single_observation_space, self.single_action_space = _spaces(imagination, obs_type)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seed)
        start = self.imagination.start(self.np_random, self.num_envs)
        self._source, self._state, self._initial, self._frame, self._pixels = start
        self._root_x = self.imagination.start_root_x(self._source)
        self._steps = np.zeros(self.num_envs, np.int64)
        self._done = np.zeros(self.num_envs, bool)
        infos = {"start_frame": self._source.copy(), "_start_frame": np.ones(self.num_envs, bool)}
        return self._batch_observations(), infos

    def _batch_observations(self):
        pixels = None if self._pixels is None else self._pixels.copy()
        return _observations(self.obs_type, pixels, self._state.copy())

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("Call reset() before step().")
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != self.action_space.shape:
            raise ValueError(
                f"Expected actions of shape {self.action_space.shape}, got {actions.shape}."
            )
        if not np.all(np.isfinite(actions)):
            raise ValueError("Actions contain NaN or inf.")
        actions = np.clip(actions, -1.0, 1.0)
        result = self.imagination.step(
            self._state, self._initial, self._frame, actions, self.np_random, self._root_x
        )
        reward, uncertainty = result["reward"].astype(np.float64), result["uncertainty"]
        self._state, self._pixels = result["state"], result["pixels"]
        self._root_x = result["root_x"]
        self._frame = result["frame"]
        self._steps += 1
        truncated = self._steps >= self.horizon
        if self.uncertainty_threshold is not None:
            truncated |= uncertainty > self.uncertainty_threshold
        infos: dict[str, np.ndarray] = {
            "raw_reward": result["raw_reward"],
            "uncertainty": uncertainty,
            "member": result["member"],
        }
        resetting = self._done
        if resetting.any():
            self._reset_envs(resetting, infos)
            reward[resetting] = 0.0
            truncated[resetting] = False
        active = ~resetting
        for key in ("raw_reward", "uncertainty", "member"):
            infos["_" + key] = active.copy()
        self._done = truncated.copy()
        terminated = np.zeros(self.num_envs, bool)
        return self._batch_observations(), reward, terminated, truncated, infos

    def _reset_envs(self, mask: np.ndarray, infos: dict) -> None:
        """Next-step autoreset: the envs in ``mask`` start new episodes (their step is dropped)."""
        source, state, initial, frame, pixels = self.imagination.start(
            self.np_random, int(mask.sum())
        )
        import torch

        self._source[mask], self._state[mask], self._initial[mask] = source, state, initial
        if self._root_x is not None:  # None: no floor maps
            self._root_x[mask] = self.imagination.start_root_x(source)
        if frame is not None:  # None: a states-only imagination
            rows = torch.from_numpy(mask.nonzero()[0]).to(self._frame.device)
            # the renderer's outputs are inference tensors: update them under inference mode
            with torch.inference_mode():
                self._frame[rows] = frame.to(self._frame.dtype)
            self._pixels[mask] = pixels
        self._steps[mask] = 0
        infos["start_frame"] = np.where(mask, self._source, -1)
        infos["_start_frame"] = mask.copy()
