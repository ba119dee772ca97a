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

Ray is an optional extra: ``pip install -e ".[ray]"``; without it nothing changes for
``local``, and ``ray`` fails with the install command.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

__all__ = ["EXECUTORS", "FORWARDED_VARIABLES", "Executor", "ExecutorConfig", "ordered_map"]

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


def ordered_map(
    function: Callable[[Any], Any],
    jobs: Iterable[Any],
    workers: int,
    executor: ExecutorConfig | None = None,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
) -> Iterator[Any]:
    """``function(job)`` for every job, yielded in the jobs' order, on ``workers`` processes
    or actors that each ran ``initializer(*initargs)`` first. ``function`` and
    ``initializer`` must be importable module-level functions (they travel by reference)."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}.")
    executor = executor or ExecutorConfig()
    variables = {name: os.environ[name] for name in FORWARDED_VARIABLES if name in os.environ}
    if executor.executor == "ray":
        yield from _ray_map(function, jobs, workers, executor, variables, initializer, initargs)
        return
    # The forkserver outlives this call with the environment of its first use: the workers
    # take this call's variables before the initializer runs.
    context = multiprocessing.get_context("forkserver")
    with context.Pool(workers, _Worker, (variables, initializer, initargs)) as pool:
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

    def __init__(self, variables: dict[str, str], initializer, initargs) -> None:
        os.environ.update(variables)
        if initializer is not None:
            initializer(*initargs)

    def run(self, function, job):
        return function(job)


def _ray_map(function, jobs, workers, executor, variables, initializer, initargs):
    ray = _ray()
    from ray.util import ActorPool

    if not ray.is_initialized():
        if executor.ray_address is None:
            # A local instance sized to the job, without the dashboard's extra processes.
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=executor.ray_address, log_to_driver=False)
    actor = ray.remote(num_cpus=1)(_Worker)
    actors = [actor.remote(variables, initializer, initargs) for _ in range(workers)]
    try:
        pool = ActorPool(actors)
        yield from pool.map(lambda worker, job: worker.run.remote(function, job), jobs)
    finally:
        for worker in actors:
            ray.kill(worker)
