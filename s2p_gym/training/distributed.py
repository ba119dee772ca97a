"""Data-parallel training under ``torchrun``: one process per core or GPU, gradients averaged.

``torchrun --standalone --nproc_per_node N -m s2p_gym train latent ...`` starts N copies of
the command (the generator, the latent model and the offline learners of ``s2p-gym
experiment`` take part); each reads its rank from the variables torchrun sets. Then, on every
rank:

- the same seed builds the same initial weights, and the same batch RNG draws the same
  *global* batch of ``batch_size`` samples; each rank trains on its own contiguous
  ``batch_size / N`` rows of it (:func:`shard`), fetched alone where the trainer draws indices
  first (generator chains, latent sequences);
- after every backward pass a hook on each optimiser all-reduces the gradients of its
  parameters (one flat buffer per optimiser) and divides by N before the update
  (:func:`synchronise`). The losses are means over the batch, so the average of the shards'
  gradients is the global batch's gradient: N ranks follow one process with the same batch,
  up to the order of float sums;
- random draws inside an update (the latent model's posterior samples, CQL's sampled actions)
  come from a torch RNG reseeded per rank after the weights are built, so the shards do not
  share their noise;
- rank 0 alone writes: progress bar, logs, evaluations, checkpoints, the final model and
  ``summary.json`` (:class:`~s2p_gym.training.run.Run` asks :func:`is_main`); every rank reads
  the same checkpoint on ``--resume``.

The backend is NCCL when the ranks run on CUDA devices (rank ``r`` on ``cuda:<local rank>``,
never two ranks on one GPU) and gloo on CPUs. Without torchrun (``WORLD_SIZE`` unset or 1)
every function here is a no-op and training is what it always was.
"""

from __future__ import annotations

import atexit
import datetime
import os
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import torch

__all__ = [
    "COLLECTIVE_TIMEOUT",
    "agree",
    "barrier",
    "init",
    "is_main",
    "rank",
    "reseed_per_rank",
    "shard",
    "shard_size",
    "shutdown",
    "synchronise",
    "world_size",
]


def world_size() -> int:
    """Processes training together (1 without torchrun)."""
    return int(os.environ.get("WORLD_SIZE", "1"))


def rank() -> int:
    """This process's rank, 0 .. world_size - 1."""
    return int(os.environ.get("RANK", "0"))


def is_main() -> bool:
    """Whether this process writes the run's files (rank 0)."""
    return rank() == 0


COLLECTIVE_TIMEOUT = datetime.timedelta(hours=1)
"""How long a rank waits in a collective: the others wait in their next one while rank 0
evaluates, samples and checkpoints alone, which on a large task outlasts NCCL's default ten
minutes."""

_device = torch.device("cpu")
"""The device of this rank's collectives (its training device)."""


def _active() -> bool:
    return world_size() > 1 and torch.distributed.is_initialized()


def init(device: torch.device) -> torch.device:
    """Joins the process group torchrun set up (once per process) and returns ``device``, the
    one this rank trains on (:func:`s2p_gym.devices.resolve_device` gives each rank its own
    GPU, or refuses)."""
    global _device
    if world_size() == 1:
        return device
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if not torch.distributed.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        torch.distributed.init_process_group(backend, timeout=COLLECTIVE_TIMEOUT)
        # One group for the process's life: joining again after leaving waits forever on
        # torchrun's store, so a second command or run in this process reuses this one.
        atexit.register(_leave)
    _device = device
    return device


def shard_size(batch_size: int) -> int:
    """Rows of a global batch of ``batch_size`` that this rank trains on.

    Raises:
        ValueError: ``batch_size`` does not split evenly over the ranks.
    """
    world = world_size()
    if batch_size % world:
        raise ValueError(
            f"A batch of {batch_size} does not split evenly over {world} ranks; pass a batch "
            f"size that is a multiple of {world}."
        )
    return batch_size // world


def shard(batch: Any) -> Any:
    """This rank's contiguous rows of a global batch: an array or tensor (first axis), or a
    mapping of them (each entry sliced alike); the batch itself on one process."""
    if world_size() == 1:
        return batch
    if isinstance(batch, Mapping):
        return {key: shard(value) for key, value in batch.items()}
    size = shard_size(len(batch))
    return batch[rank() * size : (rank() + 1) * size]


def synchronise(optimizers: Iterable[torch.optim.Optimizer]) -> None:
    """Registers, on each optimiser, a hook that averages its gradients over the ranks before
    every ``step()`` (nothing on one process)."""
    if not _active():
        return
    for optimizer in optimizers:
        optimizer.register_step_pre_hook(_average_gradients)


def _average_gradients(optimizer: torch.optim.Optimizer, *_: Any) -> None:
    gradients = [
        parameter.grad
        for group in optimizer.param_groups
        for parameter in group["params"]
        if parameter.grad is not None
    ]
    if not gradients:
        return
    flat = torch.cat([gradient.reshape(-1) for gradient in gradients])
    torch.distributed.all_reduce(flat)
    flat /= world_size()
    offset = 0
    for gradient in gradients:
        count = gradient.numel()
        gradient.copy_(flat[offset : offset + count].view_as(gradient))
        offset += count


def reseed_per_rank(seed: int, step: int = 0) -> None:
    """Gives each rank its own torch RNG stream for the draws inside updates, from ``seed``
    and the step training starts at (call after the weights are built or restored, which
    must agree); nothing on one process, whose stream stays as it was."""
    if world_size() > 1:
        entropy = np.random.SeedSequence([seed, step, rank()]).generate_state(1)[0]
        torch.manual_seed(int(entropy))


def barrier() -> None:
    """Waits until every rank got here (nothing on one process): after rank 0 wrote what the
    others read."""
    if _active():
        torch.distributed.barrier()


def shutdown() -> None:
    """Waits until every rank is done (nothing on one process). Rank 0 evaluates and saves
    after the last step while the others are idle; a rank that exited first would take the
    group's threads down mid-collective. The group itself stays for the next command in this
    process and is left at exit."""
    if _active():
        torch.distributed.barrier()


def _leave() -> None:
    if torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def agree(flag: bool) -> bool:
    """Whether any rank's ``flag`` is set (one all-reduce), so that all ranks stop together."""
    if not _active():
        return flag
    value = torch.tensor([float(flag)], device=_device)
    torch.distributed.all_reduce(value, op=torch.distributed.ReduceOp.MAX)
    return bool(value.item())
