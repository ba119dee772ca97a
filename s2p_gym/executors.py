"""Where the embarrassingly parallel work runs: local processes, or Ray.

Dataset builds (one job per episode), augmentation (one job per batch of rollouts) and
experiment sweeps (one job per run) are lists of independent jobs whose results are consumed
in order. :func:`ordered_map` runs such a list

- ``local``: on a ``multiprocessing`` pool of ``workers`` processes on this machine (what the
  commands always did);
- ``ray``: on ``workers`` Ray actors of one CPU each, in a Ray cluster (``ray_address``, e.g.
  ``ray://head:10001`` or ``auto``) or in a local Ray instance started for the command. Each
  actor runs the initializer once (an env or a learner's datasets stay loaded across its
  jobs) with the command's dataset root and feature cache (:data:`FORWARDED_VARIABLES`), and
  results come back in the jobs' order, so what is written does not
  depend on the executor or on which actor ran which job.

Work on a CUDA ``device`` (``auto`` or ``cuda``) shares the GPUs: each Ray actor requests an
equal share of the cluster's GPUs (:func:`gpu_share`; Ray shows an actor that requests none
no GPU at all), and the local workers take this machine's GPUs in turn
(:func:`worker_gpu`), each seeing one of them.

Ray is an optional extra: ``pip install -e ".[ray]"``; without it nothing changes for
``local``, and ``ray`` fails with the install command.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

__all__ = [
    "EXECUTORS",
    "FORWARDED_VARIABLES",
    "Executor",
    "ExecutorConfig",
    "gpu_share",
    "ordered_map",
    "worker_gpu",
]

Executor = Literal["local", "ray"]
"""``local`` processes or a ``ray`` cluster (see the module docstring)."""
EXECUTORS: tuple[str, ...] = ("local", "ray")
FORWARDED_VARIABLES = ("MINARI_DATASETS_PATH", "S2P_GYM_FEATURE_CACHE", "MUJOCO_GL")
"""Environment variables a Ray actor gets from the command that started it: the datasets,
the feature cache and the rendering backend are the command's (on a cluster, put the first
two on storage every node mounts)."""


@dataclass
class ExecutorConfig:
    """Where a command's independent jobs run (the same flags for every command that has
    them)."""

    executor: Executor = "local"
    """``local``: processes on this machine; ``ray``: actors of a Ray cluster (the optional
    ``ray`` extra), one CPU each, models loaded once per actor."""
    ray_address: str | None = None
    """Address of a running Ray cluster (``auto``, ``ray://<head>:10001``); unset: a local Ray
    instance for this command."""

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {self.executor!r}.")
        if self.ray_address is not None and self.executor != "ray":
            raise ValueError("ray_address is for executor 'ray'; pass --executor ray with it.")


def gpu_share(device: str, workers: int, gpus: float) -> float:
    """The GPUs each of ``workers`` Ray actors requests for work on ``device`` in a cluster of
    ``gpus``: none on the CPU (or for ``auto`` without GPUs), else ``1 / k`` of one GPU with
    ``k`` the actors each GPU must hold for all of them to fit.

    Raises:
        ValueError: ``cuda`` in a cluster without GPUs, or a numbered GPU (Ray picks them).
    """
    if device == "cpu":
        return 0.0
    if device not in ("auto", "cuda"):
        raise ValueError(
            f"device={device!r} under Ray, which assigns each actor its GPU; pass --device cuda."
        )
    whole = int(gpus)
    if whole < 1:
        if device == "cuda":
            raise ValueError("device='cuda' but the Ray cluster has no GPU; pass --device auto.")
        return 0.0
    return 1.0 / math.ceil(workers / whole)


def worker_gpu(index: int, device: str, visible: list[str]) -> str | None:
    """The ``CUDA_VISIBLE_DEVICES`` of local worker ``index`` for work on ``device`` when this
    machine shows the GPUs ``visible``: the workers take them in turn; None (unchanged) on
    the CPU, without GPUs, or for a numbered GPU, which every worker uses as asked."""
    if device not in ("auto", "cuda") or not visible:
        return None
    return visible[index % len(visible)]


def _visible_gpus(device: str) -> list[str]:
    """The GPUs this process shows (``CUDA_VISIBLE_DEVICES``' entries, or all of them)."""
    if device not in ("auto", "cuda"):
        return []
    import torch

    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    listed = os.environ.get("CUDA_VISIBLE_DEVICES")
    names = listed.split(",") if listed else [str(index) for index in range(count)]
    return names[:count]


def ordered_map(
    function: Callable[[Any], Any],
    jobs: Iterable[Any],
    workers: int,
    executor: ExecutorConfig | None = None,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
    device: str = "cpu",
) -> Iterator[Any]:
    """``function(job)`` for every job, yielded in the jobs' order, on ``workers`` processes
    or actors that each ran ``initializer(*initargs)`` first. ``function`` and
    ``initializer`` must be importable module-level functions (they travel by reference).
    ``device``: what the jobs compute on (a :class:`~s2p_gym.config.ComputeConfig` device);
    on CUDA the workers share the GPUs (see the module docstring)."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}.")
    executor = executor or ExecutorConfig()
    variables = {name: os.environ[name] for name in FORWARDED_VARIABLES if name in os.environ}
    if executor.executor == "ray":
        yield from _ray_map(
            function, jobs, workers, executor, variables, initializer, initargs, device
        )
        return
    # The forkserver outlives this call with the environment of its first use: the workers
    # take this call's variables before the initializer runs.
    context = multiprocessing.get_context("forkserver")
    gpus = (_visible_gpus(device), device, context.Value("i", 0))
    with context.Pool(workers, _Worker, (variables, initializer, initargs, gpus)) as pool:
        yield from pool.imap(function, jobs)


def _ray():
    try:
        import ray
    except ImportError as error:
        raise ImportError(
            'executor "ray" needs Ray: pip install -e ".[ray]" (or pip install ray), or use '
            "--executor local."
        ) from error
    return ray


class _Worker:
    """A worker (a Ray actor, or called as a pool's initializer): the command's variables and
    the initializer once, then jobs."""

    def __init__(self, variables: dict[str, str], initializer, initargs, gpus=None) -> None:
        os.environ.update(variables)
        if gpus is not None:  # a local worker: its turn of the GPUs, before CUDA starts
            visible, device, counter = gpus
            with counter.get_lock():
                index, counter.value = counter.value, counter.value + 1
            gpu = worker_gpu(index, device, visible)
            if gpu is not None:
                os.environ["CUDA_VISIBLE_DEVICES"] = gpu
        if initializer is not None:
            initializer(*initargs)

    def run(self, function, job):
        return function(job)


def _ray_map(function, jobs, workers, executor, variables, initializer, initargs, device):
    ray = _ray()
    from ray.util import ActorPool

    if not ray.is_initialized():
        if executor.ray_address is None:
            # A local instance sized to the job, without the dashboard's extra processes.
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=executor.ray_address, log_to_driver=False)
    share = gpu_share(device, workers, ray.cluster_resources().get("GPU", 0))
    actor = ray.remote(num_cpus=1, num_gpus=share)(_Worker)
    actors = [actor.remote(variables, initializer, initargs) for _ in range(workers)]
    try:
        pool = ActorPool(actors)
        yield from pool.map(lambda worker, job: worker.run.remote(function, job), jobs)
    finally:
        for worker in actors:
            ray.kill(worker)
