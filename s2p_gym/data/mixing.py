"""Batches that mix real and S2P-synthetic transitions (Algorithm 1's ``f : 1 - f``).

Any offline RL code that takes a dict of arrays per step can train on the mix:

>>> sampler = MixedSampler(load_offline_data("s2p/reacher-easy-random"),
...                        load_offline_data("s2p/reacher-easy-random-s2p"), real_fraction=0.5)
>>> batch = sampler.sample(256, np.random.default_rng(0))   # numpy arrays
>>> tensors = to_tensors(batch, "cuda")                     # or torch tensors
>>> loader = DataLoader(MixedBatches(sampler, 256), batch_size=None, num_workers=2)

The batch layout is :meth:`OfflineData.sample`'s plus ``synthetic`` ``(B,)`` bool.
"""

from __future__ import annotations

import numpy as np
from torch.utils.data import IterableDataset, get_worker_info

from s2p_gym.data.loader import OfflineData

__all__ = ["MixedBatches", "MixedSampler", "draw_batch", "synthetic_indices", "to_tensors"]


def synthetic_indices(data: OfflineData) -> np.ndarray:
    """Indices of the imagined transitions of ``data``.

    Raises:
        ValueError: ``data`` flags no transition as synthetic or real (a real dataset).
    """
    if data.synthetic is None:
        raise ValueError(
            "The synthetic source carries no synthetic flags: it is a real dataset. Pass an "
            "augmented dataset (s2p-gym augment); to mix two real datasets, flag the second "
            "one's transitions: dataclasses.replace(other, synthetic=np.ones(len(other), bool))."
        )
    return np.flatnonzero(data.synthetic)


class MixedSampler:
    """Draws ``real_fraction`` of each batch from ``real`` and the rest from ``synthetic``.

    Args:
        real: the real dataset.
        synthetic: an augmented dataset; only its imagined transitions are drawn (the real
            context frames stored in front of them only serve the frame stacks).
        real_fraction: ``f``, the expected share of real transitions per batch (paper and
            COMBO: 0.5; MOPO: 0.05). ``f * B`` is rounded stochastically, so the share holds
            exactly in expectation for any batch size.
    """

    def __init__(
        self, real: OfflineData, synthetic: OfflineData, real_fraction: float = 0.5
    ) -> None:
        if not 0.0 <= real_fraction <= 1.0:
            raise ValueError(f"real_fraction must lie in [0, 1], got {real_fraction!r}.")
        self._synthetic_index = synthetic_indices(synthetic)  # refuses a real dataset
        if len(self._synthetic_index) == 0 and real_fraction < 1.0:
            raise ValueError("The synthetic dataset holds no imagined transitions.")
        if len(real) == 0 and real_fraction > 0.0:
            raise ValueError("The real dataset holds no transitions.")
        real_frames, synthetic_frames = real.frames_chw, synthetic.frames_chw
        if (real_frames is None) != (synthetic_frames is None) or (
            real_frames is not None and real_frames.shape[1:] != synthetic_frames.shape[1:]
        ):
            raise ValueError(
                "Real and synthetic frames differ: "
                f"{None if real_frames is None else real_frames.shape[1:]} vs "
                f"{None if synthetic_frames is None else synthetic_frames.shape[1:]}."
            )
        if real.states.shape[1] != synthetic.states.shape[1]:
            raise ValueError("Real and synthetic states have different sizes.")
        self.real, self.synthetic, self.real_fraction = real, synthetic, float(real_fraction)

    def sample(
        self, batch_size: int, rng: np.random.Generator, frame_stack: int = 3
    ) -> dict[str, np.ndarray]:
        """A batch of ``batch_size`` transitions, real rows first, with a ``synthetic`` flag."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}.")
        expected = self.real_fraction * batch_size
        real_count = int(np.floor(expected) + (rng.random() < expected - np.floor(expected)))
        real = self.real.batch(rng.integers(0, len(self.real), real_count), frame_stack)
        chosen = self._synthetic_index[
            rng.integers(0, len(self._synthetic_index), batch_size - real_count)
        ]
        synthetic = self.synthetic.batch(chosen, frame_stack)
        batch = {key: np.concatenate([real[key], synthetic[key]]) for key in real}
        batch["synthetic"] = np.arange(batch_size) >= real_count
        return batch


def to_tensors(batch: dict[str, np.ndarray], device="cpu") -> dict:
    """The batch as torch tensors on ``device``: pixels stay uint8 (normalise on the device,
    4x less to copy), floats become float32, flags bool."""
    import torch

    tensors = {}
    for key, value in batch.items():
        tensor = torch.from_numpy(np.ascontiguousarray(value))
        if tensor.dtype == torch.float64:
            tensor = tensor.float()
        tensors[key] = tensor.to(device, non_blocking=True)
    return tensors


def draw_batch(
    source: OfflineData | MixedSampler,
    batch_size: int,
    rng: np.random.Generator,
    frame_stack: int = 3,
) -> dict[str, np.ndarray]:
    """A batch of a :class:`MixedSampler` or a uniform one of an ``OfflineData``, both with
    the ``synthetic`` flag (all False for a dataset that flags none)."""
    if isinstance(source, MixedSampler):
        return source.sample(batch_size, rng, frame_stack)
    if not isinstance(source, OfflineData):
        raise TypeError(
            f"Expected an OfflineData or a MixedSampler, got {type(source).__name__}; load a "
            "dataset with s2p_gym.data.loader.load_offline_data."
        )
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}.")
    index = rng.integers(0, len(source), batch_size)
    batch = source.batch(index, frame_stack)
    flags = source.synthetic
    batch["synthetic"] = np.zeros(batch_size, bool) if flags is None else flags[index]
    return batch


class MixedBatches(IterableDataset):
    """Batches of a :class:`MixedSampler` (or an ``OfflineData``) as torch tensors, for a
    ``torch.utils.data.DataLoader(MixedBatches(...), batch_size=None, num_workers=n)``: the
    batches are already whole, so the loader must not batch them again.

    Args:
        source: what :func:`draw_batch` draws from.
        batch_size: transitions per batch.
        frame_stack: frames per observation.
        seed: worker ``w`` draws from ``np.random.default_rng([seed, w])`` (0 without
            workers), so workers never repeat each other's batches.
        batches: batches per pass over the dataset, split between the workers; None: endless.
    """

    def __init__(
        self,
        source: OfflineData | MixedSampler,
        batch_size: int = 256,
        frame_stack: int = 3,
        seed: int = 0,
        batches: int | None = None,
    ) -> None:
        if not isinstance(source, OfflineData | MixedSampler):
            raise TypeError(f"Expected an OfflineData or a MixedSampler, got {type(source)}.")
        if batch_size < 1 or frame_stack < 1:
            raise ValueError(
                f"batch_size and frame_stack must be >= 1, got {batch_size}, {frame_stack}."
            )
        if batches is not None and batches < 0:
            raise ValueError(f"batches must be >= 0 or None (endless), got {batches}.")
        self.source, self.batch_size, self.frame_stack = source, batch_size, frame_stack
        self.seed, self.batches = seed, batches

    def __iter__(self):
        info = get_worker_info()
        worker, workers = (0, 1) if info is None else (info.id, info.num_workers)
        rng = np.random.default_rng([self.seed, worker])
        count = None if self.batches is None else len(range(worker, self.batches, workers))
        produced = 0
        while count is None or produced < count:
            yield to_tensors(draw_batch(self.source, self.batch_size, rng, self.frame_stack))
            produced += 1
