"""Exports of offline pixel data to other learners: ``.npz`` (numpy, CORL-style single-file
scripts), d3rlpy 2.x datasets and torchrl replay buffers.

Every export writes frame stacks exactly as :class:`~s2p_gym.data.loader.OfflineData` samples
them (``(3k, H, W)`` uint8, oldest frame first, the episode's first frame repeated where the
history is short), so a learner trained on an export sees what ``s2p_gym.offline`` sees, and
:class:`~s2p_gym.envs.wrappers.StackedPixels` gives an env the same observations.

A source is an ``OfflineData`` (its transitions in episode order) or a
:class:`~s2p_gym.data.mixing.MixedSampler` (real and imagined transitions at ``f : 1 - f``,
Algorithm 1 of the paper). The ``synthetic`` flag of each transition (an S2P-augmented
dataset stores real context frames in front of its imagined ones; only
``infos["synthetic"]`` tells them apart) survives every export: a ``synthetic`` array in the
``.npz``, a ``synthetic`` entry in torchrl batches, and for d3rlpy episodes that are all-real
or all-imagined (:func:`d3rlpy_arrays`), a mixed sampler becoming d3rlpy's own
``MixedReplayBuffer``.

The ``.npz`` and d3rlpy exports materialise stacks: a 50k-transition 64 px dataset with
``frame_stack=3`` takes 50k x 9 x 64 x 64 bytes = 1.8 GB per observation array. The torchrl
buffer stores transition indices only and gathers stacks at sampling time.

torchrl's own reader is not used: in torchrl 0.11 to 0.15,
``MinariExperienceReplay(..., load_from_local_minari=True)`` fills the transitions in memory
and then keeps ``td_data.memmap_like(...)`` of them, an empty memory-mapped copy, so every
dataset (not only the s2p ones) loads as zeros. torchrl 0.10.1 reads the s2p datasets
exactly when given a versioned id (``"s2p/reacher-easy-random-v0"``); it builds the dataset
path itself, so version-less ids fail there. :func:`to_torchrl` reads through
:func:`~s2p_gym.data.loader.load_offline_data` and works with any torchrl release that
installs beside the pinned torch.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Any, Literal

import numpy as np

from s2p_gym.io import atomic_path

__all__ = [
    "d3rlpy_arrays",
    "d4rl_arrays",
    "export_arrays",
    "load_npz",
    "to_d3rlpy",
    "to_npz",
    "to_torchrl",
]

D3RLPY_PIP = "pip install 's2p-gym[d3rlpy]' (or: pip install 'd3rlpy>=2,<3')"
TORCHRL_PIP = "pip install 's2p-gym[torchrl]' (or: pip install torchrl tensordict)"


def _is_offline_data(source: Any) -> bool:
    return all(hasattr(source, name) for name in ("obs_index", "episode_start", "batch"))


def _is_mixed_sampler(source: Any) -> bool:
    return all(hasattr(source, name) for name in ("real", "synthetic", "real_fraction"))


def export_arrays(
    source: Any,
    frame_stack: int = 3,
    num_samples: int | None = None,
    seed: int = 0,
    chunk: int = 4096,
) -> dict[str, np.ndarray]:
    """The transitions of ``source`` as flat arrays.

    Args:
        source: An ``OfflineData`` (every transition, in episode order, unless
            ``num_samples`` is given) or any sampler with ``sample(batch_size, rng,
            frame_stack)`` (then ``num_samples`` is required).
        frame_stack: Frames per observation.
        num_samples: Sample this many transitions (uniformly, with ``seed``) instead.
        seed: Seed of the sampling.
        chunk: Transitions gathered at a time while sampling.

    Returns:
        ``obs``/``next_obs`` ``(N, 3k, H, W)`` uint8 (absent for state-only data),
        ``state``/``next_state``, ``action``, ``reward``, ``terminal``, ``timeout``, and
        ``episode``/``episode_step`` (int64: episode number and step within it, ``-1`` for
        sampled transitions), ``frame_stack``, and ``synthetic`` (bool, the transition was
        imagined) where the source flags it.
    """
    if num_samples is None:
        if not _is_offline_data(source):
            raise ValueError("A sampler has no fixed set of transitions: pass num_samples.")
        batch = source.batch(np.arange(len(source)), frame_stack)
        starts = source.episode_start[source.obs_index]
        episode = np.unique(starts, return_inverse=True)[1].astype(np.int64)
        episode_step = (source.obs_index - starts).astype(np.int64)
    else:
        if num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples}.")
        rng = np.random.default_rng(seed)
        parts = [
            source.sample(min(chunk, num_samples - start), rng, frame_stack)
            for start in range(0, num_samples, chunk)
        ]
        batch = {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}
        episode = np.full(num_samples, -1, np.int64)
        episode_step = np.full(num_samples, -1, np.int64)
    arrays = {
        "state": batch["state"],
        "next_state": batch["next_state"],
        "action": batch["action"],
        "reward": batch["reward"],
        "terminal": batch["terminal"],
        "timeout": batch["timeout"],
        "episode": episode,
        "episode_step": episode_step,
        "frame_stack": np.int64(frame_stack),
    }
    if num_samples is None and getattr(source, "synthetic", None) is not None:
        arrays["synthetic"] = np.asarray(source.synthetic, bool)
    elif "synthetic" in batch:
        arrays["synthetic"] = np.asarray(batch["synthetic"], bool)
    if "pixels" in batch:
        arrays["obs"], arrays["next_obs"] = batch["pixels"], batch["next_pixels"]
    return arrays


def to_npz(
    source: Any,
    path: str | os.PathLike,
    frame_stack: int = 3,
    num_samples: int | None = None,
    seed: int = 0,
    compress: bool = False,
    overwrite: bool = False,
) -> Path:
    """Writes :func:`export_arrays` of ``source`` to a plain ``.npz`` (no pickle), atomically.

    ``compress`` uses ``np.savez_compressed`` (frames compress well but write slowly).
    Read it back with :func:`load_npz` or ``np.load(path)``.
    """
    arrays = export_arrays(source, frame_stack, num_samples, seed)
    save = np.savez_compressed if compress else np.savez
    with atomic_path(path, overwrite=overwrite) as temp, open(temp, "wb") as handle:
        # A file handle, not a name: np.savez would append ".npz" to the temporary name.
        save(handle, **arrays)
    return Path(path)


def load_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of a :func:`to_npz` file, loaded into memory (``allow_pickle=False``)."""
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


# D4RL's key names, which CORL-style single-file learners read (``ReplayBuffer.
# load_d4rl_dataset``): export_arrays key -> D4RL key.
D4RL_KEYS = {
    "obs": "observations",
    "action": "actions",
    "reward": "rewards",
    "next_obs": "next_observations",
    "terminal": "terminals",
    "timeout": "timeouts",
    "synthetic": "synthetic",
    "state": "states",
    "next_state": "next_states",
}


def d4rl_arrays(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """:func:`export_arrays` (or :func:`load_npz`) arrays under D4RL's names, no copies.

    ``observations``/``next_observations`` are the ``(N, 3k, H, W)`` uint8 stacks (scale them
    to floats on the device), ``terminals``/``timeouts`` stay bool and ``synthetic`` is kept
    where present, so a CORL-style script that reads ``d4rl.qlearning_dataset(env)`` reads
    this dict instead.
    """
    if "obs" not in arrays:
        raise ValueError(
            "These arrays hold no pixel observations (a state-only dataset); D4RL's "
            "'observations' would be ambiguous: read 'state'/'next_state' directly."
        )
    return {D4RL_KEYS[key]: value for key, value in arrays.items() if key in D4RL_KEYS}


def _segments(data: Any) -> list[tuple[np.ndarray, bool]]:
    """The transition rows of ``data`` split into runs of one episode and one flag each."""
    starts = data.episode_start[data.obs_index]
    flags = np.zeros(len(data), bool) if data.synthetic is None else data.synthetic
    cuts = np.flatnonzero((np.diff(starts) != 0) | (np.diff(flags) != 0)) + 1
    return [(rows, bool(flags[rows[0]])) for rows in np.split(np.arange(len(data)), cuts)]


def d3rlpy_arrays(
    data: Any,
    frame_stack: int = 3,
    synthetic_only: bool = False,
    observation: Literal["pixels", "state"] = "pixels",
) -> dict[str, np.ndarray]:
    """The step-aligned arrays of a d3rlpy 2.x ``MDPDataset`` for an ``OfflineData``.

    d3rlpy stores one observation per step and reads the next observation from the next
    row; an episode of ``n`` rows that ends in a timeout yields ``n - 1`` transitions and
    one that ends in a terminal yields ``n`` (the last with a zero next observation, never
    bootstrapped). So every run of rows that does not end in a terminal gets its final
    observation appended as an extra row (zero action and reward, ``timeout=1``), and all
    ``T`` transitions survive: row ``t`` is ``(o_t, a_t, r_t)`` and the transition reads
    ``o_{t+1}`` from row ``t + 1``, the final observation included.

    A run is an episode, cut where the ``synthetic`` flag changes: an augmented episode's
    real context transitions and its imagined ones become two d3rlpy episodes (the stacks
    are materialised, so the imagined rows keep their real context frames), and every
    d3rlpy episode is all-real or all-imagined. ``synthetic_only`` keeps the imagined runs
    alone (all runs when ``data`` has no flags, as :class:`~s2p_gym.data.mixing.MixedSampler`
    reads it).

    ``observation="state"`` stores each row's state vector instead of its frame stack (the
    learner of a state-based baseline; ``frame_stack`` is then unused, and a dataset without
    frames can be exported).

    Returns ``observations`` ``(R, 3k, H, W)`` uint8 (``(R, ns)`` float32 for states),
    ``actions`` ``(R, na)``, ``rewards``
    ``(R, 1)``, ``terminals`` ``(R,)`` and ``timeouts`` ``(R,)`` float32, ``is_padding``
    ``(R,)`` bool marking the appended rows and ``synthetic`` ``(R,)`` bool, the flag of each
    row's run.
    """
    if not _is_offline_data(data):
        raise TypeError(
            "d3rlpy_arrays needs an OfflineData (whole episodes); for a MixedSampler call "
            "to_d3rlpy(sampler), which builds a d3rlpy MixedReplayBuffer."
        )
    if observation not in ("pixels", "state"):
        raise ValueError(f"observation is 'pixels' or 'state', got {observation!r}.")
    if observation == "pixels" and data.frames_chw is None:
        raise ValueError("This dataset stores states only: export it with observation='state'.")
    frames, transition, padding, flags = [], [], [], []
    for rows, synthetic in _segments(data):
        if synthetic_only and data.synthetic is not None and not synthetic:
            continue
        ends_in_terminal = bool(data.terminals[rows[-1]])
        extra = [] if ends_in_terminal else [data.obs_index[rows[-1]] + 1]  # final observation
        frames.append(np.concatenate([data.obs_index[rows], extra]).astype(np.int64))
        transition.append(np.concatenate([rows, [-1] * len(extra)]).astype(np.int64))
        padding.append(np.arange(len(frames[-1])) >= len(rows))
        flags.append(np.full(len(frames[-1]), synthetic))
    if not frames:
        raise ValueError("No transitions to export: the data holds no imagined transitions.")
    frame_rows, source_rows = np.concatenate(frames), np.concatenate(transition)
    is_padding = np.concatenate(padding)
    real = ~is_padding
    count, action_dim = len(frame_rows), data.actions.shape[1]
    actions = np.zeros((count, action_dim), np.float32)
    rewards = np.zeros((count, 1), np.float32)
    terminals = np.zeros(count, np.float32)
    actions[real] = data.actions[source_rows[real]]
    rewards[real, 0] = data.rewards[source_rows[real]]
    terminals[real] = data.terminals[source_rows[real]]
    if observation == "state":
        observations = np.asarray(data.states[frame_rows], np.float32)
    else:
        observations = data.stack_frames(frame_rows, frame_stack)
    return {
        "observations": observations,
        "actions": actions,
        "rewards": rewards,
        "terminals": terminals,
        "timeouts": is_padding.astype(np.float32),
        "is_padding": is_padding,
        "synthetic": np.concatenate(flags),
    }


def _import_d3rlpy():
    try:
        import d3rlpy
    except ImportError:
        message = f"to_d3rlpy needs d3rlpy 2.x, which is not installed: {D3RLPY_PIP}"
        raise ImportError(message) from None
    return d3rlpy


def _mdp_dataset(d3rlpy, arrays: dict[str, np.ndarray]):
    return d3rlpy.dataset.MDPDataset(
        observations=arrays["observations"],
        actions=arrays["actions"],
        rewards=arrays["rewards"],
        terminals=arrays["terminals"],
        timeouts=arrays["timeouts"],
        action_space=d3rlpy.ActionSpace.CONTINUOUS,
    )


@functools.cache
def _mixed_buffer_class():
    """d3rlpy is imported lazily, so the subclass of its buffer is made on first use."""
    import d3rlpy

    class MixedBuffer(d3rlpy.dataset.MixedReplayBuffer):
        """d3rlpy's ``MixedReplayBuffer`` that ``fit`` can train on: d3rlpy 2.8 sizes the
        networks from one ``sample_transition()``, which the original refuses."""

        def sample_transition(self):
            # d3rlpy draws from numpy's global generator (seeded by d3rlpy.seed)
            secondary = np.random.random() < self._secondary_mix_ratio  # noqa: NPY002
            buffer = self._secondary_replay_buffer if secondary else self._primary_replay_buffer
            return buffer.sample_transition()

    return MixedBuffer


def to_d3rlpy(
    source: Any, frame_stack: int = 3, observation: Literal["pixels", "state"] = "pixels"
):
    """A d3rlpy 2.x dataset of an ``OfflineData`` or a ``MixedSampler``.

    An ``OfflineData`` becomes an ``MDPDataset`` of :func:`d3rlpy_arrays` (its episodes in
    the order of the arrays, so ``d3rlpy_arrays(data)["synthetic"]`` flags their rows). A
    :class:`~s2p_gym.data.mixing.MixedSampler` becomes (a subclass of) d3rlpy's
    ``MixedReplayBuffer`` that ``fit`` accepts: the real data as primary buffer, the imagined
    transitions alone as secondary one, drawn at ``1 - real_fraction`` of each mini-batch
    (``real_fraction`` 0 or 1: that one buffer).

    Train d3rlpy's pixel algorithms on it with their default (channel-first) encoders and
    ``observation_scaler=d3rlpy.preprocessing.PixelObservationScaler()``, which maps the
    uint8 frames to [0, 1] (without it the networks see 0-255); the observations are already
    frame-stacked, so use no ``FrameStackTransitionPicker`` (it pads short histories with
    zeros, where the s2p datasets repeat the first frame), and evaluate on
    :func:`~s2p_gym.envs.wrappers.make_stacked` envs. ``observation="state"`` exports the
    state vectors instead (:func:`d3rlpy_arrays`): d3rlpy's learners on states, evaluated on
    the env made with ``obs_type="state"``.

    Raises:
        ImportError: d3rlpy is not installed (it is not a dependency of s2p-gym).
    """
    d3rlpy = _import_d3rlpy()
    if not _is_mixed_sampler(source):
        return _mdp_dataset(d3rlpy, d3rlpy_arrays(source, frame_stack, observation=observation))
    real_fraction = source.real_fraction
    real = None
    if real_fraction > 0.0:
        real = d3rlpy_arrays(source.real, frame_stack, observation=observation)
    imagined = None
    if real_fraction < 1.0:
        imagined = d3rlpy_arrays(source.synthetic, frame_stack, True, observation)
    if imagined is None or real is None:
        return _mdp_dataset(d3rlpy, real if imagined is None else imagined)
    return _mixed_buffer_class()(
        primary_replay_buffer=_mdp_dataset(d3rlpy, real),
        secondary_replay_buffer=_mdp_dataset(d3rlpy, imagined),
        secondary_mix_ratio=1.0 - real_fraction,
    )


def _import_torchrl():
    try:
        import tensordict  # noqa: F401
        import torchrl
    except ImportError:
        message = f"to_torchrl needs torchrl, which is not installed: {TORCHRL_PIP}"
        raise ImportError(message) from None
    return torchrl


class _GatherTransitions:
    """The transform of a :func:`to_torchrl` buffer: its storage holds ``(part, row)`` pairs
    (part 0 the real data, 1 the synthetic one), and every sampled or indexed batch is
    turned into transitions by :meth:`OfflineData.batch`, stacks gathered then."""

    def __init__(self, parts: tuple[Any, ...], frame_stack: int) -> None:
        self.parts, self.frame_stack = parts, frame_stack

    def _gather(self, part: np.ndarray, row: np.ndarray) -> dict[str, np.ndarray]:
        batch: dict[str, np.ndarray] = {}
        for number, data in enumerate(self.parts):
            chosen = part == number
            if not chosen.any():
                continue
            for key, value in data.batch(row[chosen], self.frame_stack).items():
                if key not in batch:
                    batch[key] = np.empty((len(row), *value.shape[1:]), value.dtype)
                batch[key][chosen] = value
        return batch

    def __call__(self, stored):
        import torch
        from tensordict import TensorDict

        shape = stored.batch_size
        flat = stored.reshape(-1)
        batch = self._gather(flat["part"].numpy(), flat["row"].numpy())
        tensor = {key: torch.from_numpy(value) for key, value in batch.items()}
        terminal, timeout = tensor["terminal"][:, None], tensor["timeout"][:, None]
        next_entries = {
            "state": tensor["next_state"],
            "reward": tensor["reward"][:, None],
            "terminated": terminal,
            "truncated": timeout,
            "done": terminal | timeout,
        }
        entries = {"state": tensor["state"], "action": tensor["action"]}
        if "pixels" in tensor:  # torchrl's name for a Box observation (GymWrapper)
            entries["observation"], next_entries["observation"] = (
                tensor["pixels"],
                tensor["next_pixels"],
            )
        transitions = TensorDict(
            {**entries, "next": TensorDict(next_entries, batch_size=[len(flat)])},
            batch_size=[len(flat)],
        )
        transitions.update(flat.select("part", "row", "synthetic"))
        return transitions.reshape(shape)


@functools.cache
def _ratio_sampler_class():
    """torchrl's ``Sampler`` is imported lazily, so its subclass is made on first use."""
    import torch
    from torchrl.data.replay_buffers.samplers import Sampler

    class RatioSampler(Sampler):
        """Draws ``real_fraction`` of each batch from storage rows ``[0, real_count)`` and the
        rest from the rows after, ``real_fraction * B`` rounded stochastically as
        :class:`~s2p_gym.data.mixing.MixedSampler` does."""

        def __init__(self, real_count: int, real_fraction: float) -> None:
            super().__init__()
            self.real_count, self.real_fraction = real_count, real_fraction

        def sample(self, storage, batch_size: int):
            expected = self.real_fraction * batch_size
            whole = math.floor(expected)
            real = whole + int(torch.rand((), generator=self._rng) < expected - whole)
            index = torch.cat(
                [
                    torch.randint(0, self.real_count, (real,), generator=self._rng),
                    torch.randint(
                        self.real_count, len(storage), (batch_size - real,), generator=self._rng
                    ),
                ]
            )
            return index, {}

        def _empty(self) -> None:
            pass

        def dumps(self, path) -> None:
            pass

        def loads(self, path) -> None:
            pass

        def state_dict(self) -> dict[str, Any]:
            return {"real_count": self.real_count, "real_fraction": self.real_fraction}

        def load_state_dict(self, state_dict: dict[str, Any]) -> None:
            self.real_count = state_dict["real_count"]
            self.real_fraction = state_dict["real_fraction"]

    return RatioSampler


def _torchrl_rows(source: Any) -> tuple[tuple[Any, ...], np.ndarray, np.ndarray, np.ndarray]:
    """``(parts, part, row, synthetic)`` of the storage of a :func:`to_torchrl` buffer."""
    from s2p_gym.data.mixing import synthetic_indices

    if _is_mixed_sampler(source):
        real_fraction = source.real_fraction
        real = np.arange(len(source.real)) if real_fraction > 0.0 else np.zeros(0, np.int64)
        imagined = synthetic_indices(source.synthetic)
        imagined = imagined if real_fraction < 1.0 else np.zeros(0, np.int64)
        part = np.repeat([0, 1], [len(real), len(imagined)])
        return (source.real, source.synthetic), part, np.concatenate([real, imagined]), part == 1
    if _is_offline_data(source):
        flags = np.zeros(len(source), bool) if source.synthetic is None else source.synthetic
        return (source,), np.zeros(len(source), np.int64), np.arange(len(source)), flags
    raise TypeError(
        f"to_torchrl takes an OfflineData or a MixedSampler, got {type(source).__name__}; "
        "load a dataset with s2p_gym.data.loader.load_offline_data."
    )


def to_torchrl(source: Any, frame_stack: int = 3, batch_size: int = 256):
    """A torchrl ``TensorDictReplayBuffer`` over an ``OfflineData`` or a ``MixedSampler``.

    ``buffer.sample()`` returns ``batch_size`` transitions in torchrl's layout:
    ``observation`` ``(B, 3k, H, W)`` uint8 (the name torchrl's ``GymWrapper`` gives the
    observation of a :class:`~s2p_gym.envs.wrappers.StackedPixels` env), ``state``,
    ``action``, ``synthetic`` ``(B,)`` bool, and under ``"next"`` ``observation``, ``state``,
    ``reward`` ``(B, 1)``, ``terminated``, ``truncated``, ``done`` ``(B, 1)`` bool. A mixed
    sampler's batches hold ``real_fraction`` real transitions in expectation, drawn as
    :class:`~s2p_gym.data.mixing.MixedSampler` draws them; ``OfflineData`` batches are uniform.

    The storage holds transition indices only; frame stacks are gathered when a batch is
    sampled (or indexed: ``buffer[:]`` materialises everything), so the buffer takes no more
    memory than the data. torchrl's own ``MinariExperienceReplay`` is not used (see the
    module docstring).

    Raises:
        ImportError: torchrl is not installed (it is not a dependency of s2p-gym).
    """
    _import_torchrl()
    import torch
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

    if isinstance(frame_stack, bool) or not isinstance(frame_stack, int) or frame_stack < 1:
        raise ValueError(f"frame_stack must be an int >= 1, got {frame_stack!r}.")
    parts, part, row, synthetic = _torchrl_rows(source)
    if len(row) == 0:
        raise ValueError("No transitions to put in the buffer.")
    real_count = int((part == 0).sum())
    mixed = 0 < real_count < len(row)
    sampler = _ratio_sampler_class()(real_count, source.real_fraction) if mixed else None
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(len(row)),
        sampler=sampler or RandomSampler(),
        batch_size=batch_size,
        transform=_GatherTransitions(parts, frame_stack),
    )
    stored = {
        "part": torch.from_numpy(part.astype(np.int64)),
        "row": torch.from_numpy(row.astype(np.int64)),
        "synthetic": torch.from_numpy(np.asarray(synthetic, bool)),
    }
    buffer.extend(TensorDict(stored, batch_size=[len(row)]))
    return buffer
