"""Reading an s2p (or any Dict pixels+state) Minari dataset as transition arrays, fast.

Each episode of T steps stores T+1 observations. :class:`OfflineData` keeps every frame
exactly once, in episode order, and indexes transitions into it: transition ``i`` goes from
frame ``obs_index[i]`` to frame ``obs_index[i] + 1``. Frame stacks are gathered at sampling
time, clamped at the episode's first frame, so memory stays at the raw pixel bytes (plus
T+1/T for the final observations) instead of ``frame_stack`` times them.

Frames are held channel-first, ``(F, 3, H, W)``: a stack is then one fancy-index gather that
reshapes to ``(B, 3k, H, W)`` for free, where gathering ``(F, H, W, 3)`` frames would need a
transpose of every batch, which costs more than the gather.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from s2p_gym.data.ids import CARD_FILE, NAMESPACE, DatasetId

__all__ = [
    "OfflineData",
    "build_identity",
    "load_offline_data",
    "open_dataset",
    "other_build_warning",
]


@dataclass
class OfflineData:
    """Transitions of an offline pixel dataset.

    Attributes:
        frames_chw: ``(F, 3, H, W)`` uint8, every observation of every episode (None if the
            dataset stores states only); :attr:`frames` is the same memory as ``(F, H, W, 3)``.
        states: ``(F, ns)`` float32, the state of each frame.
        episode_start: ``(F,)`` int64, index of the first frame of each frame's episode.
        obs_index: ``(N,)`` int64, the frame of each transition's observation.
        actions: ``(N, na)`` float32.
        rewards: ``(N,)`` float32.
        terminals: ``(N,)`` bool, the episode ended by the task (no bootstrapping).
        timeouts: ``(N,)`` bool, the episode was truncated after this transition.
        synthetic: ``(N,)`` bool, the transition was imagined (S2P-augmented datasets, from
            ``infos["synthetic"]``); None for real datasets.
        requirements: the dataset's Minari requirements; an s2p dataset names the exact
            simulator versions that produced its episodes (another MuJoCo release simulates
            other episodes from the same seed).
        physics: ``(F, P)`` float64, each frame's ``infos["physics"]``, and
        scene: ``(F, S)`` float64, its ``infos["scene"]``: what renders the frame again and
            locates its bodies (read with ``with_physics=True``; None otherwise).
    """

    frames_chw: np.ndarray | None
    states: np.ndarray
    episode_start: np.ndarray
    obs_index: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    synthetic: np.ndarray | None = None
    requirements: tuple[str, ...] = ()
    physics: np.ndarray | None = None
    scene: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.obs_index)

    @property
    def frames(self) -> np.ndarray | None:
        """``(F, H, W, 3)`` uint8 view of the frames (no copy)."""
        return None if self.frames_chw is None else self.frames_chw.transpose(0, 2, 3, 1)

    def resized(self, size: int) -> OfflineData:
        """The same data with frames resized to ``size`` (bilinear, antialiased)."""
        if self.frames_chw is None or self.frames_chw.shape[-1] == size:
            return self
        import torch
        import torch.nn.functional as F

        resized = np.empty((len(self.frames_chw), 3, size, size), np.uint8)
        for start in range(0, len(resized), 512):
            chunk = torch.from_numpy(self.frames_chw[start : start + 512]).float()
            chunk = F.interpolate(chunk, size=(size, size), mode="bilinear", antialias=True)
            resized[start : start + 512] = chunk.round().clamp(0, 255).byte().numpy()
        return dataclasses.replace(self, frames_chw=resized)

    @property
    def next_obs_index(self) -> np.ndarray:
        """The frame of each transition's next observation."""
        return self.obs_index + 1

    def _history(self, frame_index: np.ndarray, length: int) -> np.ndarray:
        """Frame indices ``t-length+1 .. t`` per row, clamped at each episode's first frame."""
        history = frame_index[:, None] - np.arange(length - 1, -1, -1)[None, :]
        return np.maximum(history, self.episode_start[frame_index][:, None])

    def stack_frames(self, frame_index: np.ndarray, frame_stack: int) -> np.ndarray:
        """``(B, 3 * k, H, W)`` uint8: frames ``t-k+1 .. t`` (oldest first), channel-first,
        repeating the episode's first frame where the history is shorter than ``k``."""
        if self.frames_chw is None:
            raise ValueError("This dataset stores states only; it has no frames to stack.")
        if frame_stack < 1:
            raise ValueError(f"frame_stack must be >= 1, got {frame_stack}.")
        stacked = self.frames_chw[self._history(frame_index, frame_stack)]
        return stacked.reshape(len(frame_index), -1, *stacked.shape[-2:])

    def sample(
        self, batch_size: int, rng: np.random.Generator, frame_stack: int = 3
    ) -> dict[str, np.ndarray]:
        """A uniform batch of transitions.

        Returns ``pixels``/``next_pixels`` ``(B, 3k, H, W)`` uint8 (absent for state-only
        data), ``state``/``next_state`` ``(B, ns)``, ``action``, ``reward``, ``terminal``,
        ``timeout``.
        """
        index = rng.integers(0, len(self), batch_size)
        return self.batch(index, frame_stack)

    def batch(self, index: np.ndarray, frame_stack: int = 3) -> dict[str, np.ndarray]:
        """The transitions at ``index``, in the layout of :meth:`sample`."""
        frame, next_frame = self.obs_index[index], self.obs_index[index] + 1
        batch = {
            "state": self.states[frame],
            "next_state": self.states[next_frame],
            "action": self.actions[index],
            "reward": self.rewards[index],
            "terminal": self.terminals[index],
            "timeout": self.timeouts[index],
        }
        if self.frames_chw is not None:
            if frame_stack < 1:
                raise ValueError(f"frame_stack must be >= 1, got {frame_stack}.")
            # Observation and next observation share k - 1 frames (and the same episode start,
            # so the same clamping): gather k + 1 frames once and slice both stacks from it.
            both = self.frames_chw[self._history(next_frame, frame_stack + 1)]
            shape = (len(index), 3 * frame_stack, *both.shape[-2:])
            batch["pixels"] = both[:, :frame_stack].reshape(shape)
            batch["next_pixels"] = both[:, 1:].reshape(shape)
        return batch


def load_offline_data(
    dataset,
    progress: bool = True,
    with_physics: bool = False,
    frames_file: str | os.PathLike | None = None,
    with_frames: bool = True,
) -> OfflineData:
    """Reads a Minari dataset (object, id or folder: :func:`open_dataset`) whose observations
    are ``{"pixels", "state"}`` dicts or plain state vectors into :class:`OfflineData`;
    ``with_physics`` reads each frame's ``infos["physics"]`` and ``infos["scene"]`` too (an
    s2p dataset stores them).

    ``frames_file`` keeps the frames out of memory, for datasets larger than RAM: they are
    written once, an episode at a time, into that ``.npy`` file, and :attr:`frames_chw` is a
    read-only memory map of it, so sampling reads only the pages its batches touch (the
    operating system's page cache keeps the hot ones). A file written for the same dataset
    build is reused; batches are the same as from memory for the same seed.

    ``with_frames=False`` keeps no frames (:attr:`frames_chw` is ``None``), for readers of
    states alone: a 64 px dataset of 50k steps then needs 0.6 GB less."""
    dataset = open_dataset(dataset)
    total_steps, total_episodes = dataset.total_steps, dataset.total_episodes
    total_frames = total_steps + total_episodes
    frames = states = None
    mapped = _MappedFrames(frames_file, dataset) if frames_file is not None else None
    actions = rewards = terminals = timeouts = None
    episode_start = np.empty(total_frames, np.int64)
    obs_index = np.empty(total_steps, np.int64)
    synthetic = physics = scene = None
    frame_cursor = step_cursor = 0
    episodes = dataset.iterate_episodes()
    for episode in tqdm(episodes, total=total_episodes, desc="loading", disable=not progress):
        episode_states, episode_pixels = _observations_of(episode)
        steps = len(episode.rewards)
        if states is None:
            states = np.empty((total_frames, episode_states.shape[-1]), np.float32)
            actions = np.empty((total_steps, *episode.actions.shape[1:]), np.float32)
            rewards = np.empty(total_steps, np.float32)
            terminals = np.empty(total_steps, bool)
            timeouts = np.empty(total_steps, bool)
            if episode_pixels is not None and with_frames:
                height, width, channels = episode_pixels.shape[1:]
                shape = (total_frames, channels, height, width)
                frames = mapped.open(shape) if mapped is not None else np.empty(shape, np.uint8)
        frame_slice = slice(frame_cursor, frame_cursor + steps + 1)
        step_slice = slice(step_cursor, step_cursor + steps)
        states[frame_slice] = episode_states
        if frames is not None and (mapped is None or mapped.writing):
            frames[frame_slice] = episode_pixels.transpose(0, 3, 1, 2)
        episode_start[frame_slice] = frame_cursor
        obs_index[step_slice] = np.arange(frame_cursor, frame_cursor + steps)
        actions[step_slice] = episode.actions
        rewards[step_slice] = episode.rewards
        terminals[step_slice] = episode.terminations
        timeouts[step_slice] = episode.truncations
        flags = episode.infos.get("synthetic") if isinstance(episode.infos, dict) else None
        if flags is not None:
            if synthetic is None:
                synthetic = np.zeros(total_steps, bool)
            # infos has one entry per observation; a transition is imagined when its next
            # observation is.
            synthetic[step_slice] = np.asarray(flags, bool).reshape(-1)[1:]
        if with_physics:
            physics, scene = _read_physics(episode, frame_slice, total_frames, physics, scene)
        frame_cursor += steps + 1
        step_cursor += steps
    if states is None:
        raise ValueError("The dataset has no episodes.")
    if mapped is not None and frames is not None:
        frames = mapped.finish()
    if (frame_cursor, step_cursor) != (total_frames, total_steps):
        raise ValueError(
            f"The dataset's metadata announces {total_steps} steps in {total_episodes} episodes "
            f"but its episodes hold {step_cursor} steps; the dataset is damaged."
        )
    return OfflineData(
        frames_chw=frames,
        states=states,
        episode_start=episode_start,
        obs_index=obs_index,
        actions=actions,
        rewards=rewards,
        terminals=terminals,
        timeouts=timeouts,
        synthetic=synthetic,
        requirements=tuple(dataset.storage.metadata.get("requirements", ())),
        physics=physics,
        scene=scene,
    )


def _observations_of(episode) -> tuple[np.ndarray, np.ndarray | None]:
    """An episode's states and pixels (None for state-only data), checked to hold one
    observation more than steps."""
    observations = episode.observations
    if isinstance(observations, dict):
        if "state" not in observations:
            raise ValueError(
                f"Expected observations with a 'state' entry, got keys {list(observations)}."
            )
        states, pixels = observations["state"], observations.get("pixels")
    else:
        states, pixels = observations, None
    steps = len(episode.rewards)
    if len(states) != steps + 1:
        raise ValueError(
            f"Episode {episode.id} has {len(states)} observations for {steps} steps; expected "
            "steps + 1 (the final observation included)."
        )
    return states, pixels


def open_dataset(dataset):
    """A Minari dataset from an id (``s2p/reacher-easy-random[-v0]``, read from
    ``MINARI_DATASETS_PATH``) or a dataset folder (one that holds ``data/``, or ``data/``
    itself: a dataset outside the Minari root, such as a 100k-step build kept apart); a
    ``MinariDataset`` is returned as it is."""
    if not isinstance(dataset, (str, os.PathLike)):
        return dataset
    import minari

    path = Path(dataset).expanduser()
    if path.is_dir():
        data_path = path / "data" if (path / "data").is_dir() else path
        return minari.MinariDataset(str(data_path))
    _check_namespace(str(dataset))
    return minari.load_dataset(str(dataset))


def build_identity(dataset) -> dict:
    """What identifies a build of a Minari dataset (object): its id, counts and requirements
    (an s2p dataset's name the simulator versions), and the SHA-256 of its card where it has
    one (every s2p build writes a new card, so a rebuild of the same size under the same id is
    told apart). Files derived from a dataset (memory-mapped frames, encoded features) are
    keyed by it, so a rebuilt dataset never reads stale ones."""
    metadata = dataset.storage.metadata
    card = Path(dataset.storage.data_path).parent / CARD_FILE
    return {
        "dataset_id": metadata.get("dataset_id"),
        "total_steps": dataset.total_steps,
        "total_episodes": dataset.total_episodes,
        "requirements": list(metadata.get("requirements", [])),
        "card_sha256": hashlib.sha256(card.read_bytes()).hexdigest() if card.is_file() else None,
    }


def _check_namespace(dataset_id: str) -> None:
    """Minari ids carry a namespace: ``cheetah-run-mixed`` alone would fail deep inside Minari
    with a message about downloading; name the id that was meant instead."""
    if "/" in dataset_id:
        return

    try:
        DatasetId.parse(f"{NAMESPACE}/{dataset_id}")
    except ValueError:
        return
    raise ValueError(
        f"Dataset ids carry their namespace: pass '{NAMESPACE}/{dataset_id}' instead of "
        f"'{dataset_id}'."
    )


class _MappedFrames:
    """The ``.npy`` file behind a memory-mapped ``frames_chw``: reused when a sidecar JSON says
    it holds this dataset build's frames, else written (to a temporary name, renamed when
    complete, so an interrupted load never leaves a file that looks whole)."""

    def __init__(self, path: str | os.PathLike, dataset) -> None:
        import json

        self.path = Path(path)
        if self.path.suffix != ".npy":
            raise ValueError(f"frames_file must end in .npy, got {self.path}.")
        self.identity = build_identity(dataset)
        self.sidecar = self.path.with_suffix(".json")
        self.writing = not (
            self.path.is_file()
            and self.sidecar.is_file()
            and json.loads(self.sidecar.read_text()) == self.identity
        )
        self._temporary = self.path.with_name(f".{self.path.name}.partial")
        self._array: np.ndarray | None = None

    def open(self, shape: tuple[int, ...]) -> np.ndarray:
        if not self.writing:
            array = np.load(self.path, mmap_mode="r")
            if array.shape != shape or array.dtype != np.uint8:
                raise ValueError(f"{self.path} holds {array.shape} {array.dtype}, not {shape}.")
            return array
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._array = np.lib.format.open_memmap(self._temporary, "w+", np.uint8, shape)
        return self._array

    def finish(self) -> np.ndarray:
        import json

        if self.writing:
            self._array.flush()
            del self._array
            os.replace(self._temporary, self.path)
            self.sidecar.write_text(json.dumps(self.identity, indent=2) + "\n")
        return np.load(self.path, mmap_mode="r")


def _read_physics(episode, frames: slice, total_frames: int, physics, scene):
    """Copies one episode's ``infos["physics"]`` and ``infos["scene"]`` into the dataset-wide
    arrays (allocated at the first episode)."""
    infos = episode.infos if isinstance(episode.infos, dict) else {}
    if "physics" not in infos or "scene" not in infos:
        raise ValueError(
            f"Episode {episode.id} stores no infos['physics'] and infos['scene']; only datasets "
            "built by `s2p-gym datasets build` can be read with_physics."
        )
    episode_physics = np.asarray(infos["physics"], np.float64)
    episode_scene = np.asarray(infos["scene"], np.float64).reshape(len(episode_physics), -1)
    if physics is None:
        physics = np.empty((total_frames, episode_physics.shape[1]), np.float64)
        scene = np.empty((total_frames, episode_scene.shape[1]), np.float64)
    physics[frames], scene[frames] = episode_physics, episode_scene
    return physics, scene


def other_build_warning(
    model: str, dataset: str, trained_on: list[list[str]], installed: Sequence[str]
) -> str | None:
    """The warning for a model (``model`` names it) whose weights trained on ``dataset`` built
    with other requirements than the installed copy's, or None when none differ.

    ``trained_on`` lists every requirement list the weights trained under. Another MuJoCo
    release simulates other episodes from the same seed, so held-out indices then point at
    episodes the model never saw held out."""
    other = [r for r in trained_on if list(r) != list(installed)]
    if not other:
        return None
    return (
        f"{model} trained on {dataset} as built with {other}; the installed copy was built "
        f"with {list(installed)}, so its episodes differ from those the run trained on and held "
        "out. Rebuild the dataset under the run's versions to compare like with like."
    )
