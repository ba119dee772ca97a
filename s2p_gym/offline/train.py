"""Training one offline learner on any batch source, with evaluation on the real env.

``batch_source`` is anything with ``sample(batch_size, rng, frame_stack) -> dict`` in the
layout of :meth:`s2p_gym.data.loader.OfflineData.sample`: an ``OfflineData`` of real or
synthetic transitions, or a sampler mixing both. :func:`train` leaves in the run folder
(:class:`s2p_gym.training.run.Run`):

- ``config.json``: the training config, task, seed, run settings and the caller's metadata;
- ``eval.csv``: ``step, return_mean, return_std, normalized_score, normalized_std`` after
  every ``eval_every`` gradient steps (the real env, ``eval_episodes`` episodes);
- ``train.csv``: the losses every ``log_every`` steps;
- ``curve.png``: normalised score (raw return for tasks without reference scores) against
  gradient steps;
- ``policy.safetensors`` + ``policy.json``: the final learner (reload with
  :func:`s2p_gym.offline.algorithms.load_algorithm`);
- ``checkpoints/step_<N>/learner.*``: networks, optimisers, RNG states and counters;
  ``--resume`` continues from the newest bit for bit;
- ``summary.json``: written last, so its presence means the run finished.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from s2p_gym.checkpoint import load_tensors, random_state, restore_random_state, save_tensors
from s2p_gym.io import atomic_path, write_json
from s2p_gym.offline.algorithms import (
    ALGORITHMS,
    Algo,
    LearnerConfig,
    OfflineAlgorithm,
    make_algorithm,
)
from s2p_gym.offline.evaluation import evaluate_policy, evaluate_state_policy, evaluation_seed
from s2p_gym.offline.latent_features import acting_policy
from s2p_gym.plot import Series, line_plot
from s2p_gym.tasks import get_task
from s2p_gym.training import distributed
from s2p_gym.training.run import Run, RunConfig

__all__ = [
    "BatchSource",
    "EVAL_HEADER",
    "OfflineTrainConfig",
    "latent_evaluator",
    "read_eval_log",
    "state_evaluator",
    "train",
]

EVAL_HEADER = ["step", "return_mean", "return_std", "normalized_score", "normalized_std"]
CHECKPOINT = "learner"
"""Name of the checkpoint files in each checkpoint folder (``learner.safetensors``/``.json``)."""

STANDARDIZER_SAMPLE = 10_000
"""Transitions drawn (with replacement) to fit a vector learner's standardisation."""
STANDARDIZER_STREAM = 1
"""Second word of the seed of the standardisation's sample."""

Evaluator = Callable[[OfflineAlgorithm, int], dict[str, Any]]


class BatchSource(Protocol):
    """What :func:`train` samples from (``OfflineData``, a mixing sampler, ...)."""

    def sample(
        self, batch_size: int, rng: np.random.Generator, frame_stack: int = 3
    ) -> dict[str, np.ndarray]: ...


@dataclass
class TrainSchedule:
    """Which learner trains, the schedule and the evaluation: the settings of every learner
    (:class:`OfflineTrainConfig` adds each learner's own)."""

    algo: Algo = "iql"
    """Learner (a name of :data:`~s2p_gym.offline.algorithms.ALGORITHMS`); its settings are
    the group of the same name."""
    steps: int = 100_000
    """Gradient steps."""
    batch_size: int = 128
    """Transitions per gradient step (paper: 128)."""
    frame_stack: int = 3
    """Frames per observation (the loader's and the evaluation's stacking)."""
    eval_every: int = 10_000
    """Gradient steps between evaluations on the real env (and at the last step)."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
    checkpoint_every: int | None = None
    """Gradient steps between resumable checkpoints (unset: at every evaluation)."""
    log_every: int = 1_000
    """Gradient steps between rows of ``train.csv``."""

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise ValueError(f"Unknown algo {self.algo!r}; choose {', '.join(ALGORITHMS)}.")
        for name in ("steps", "batch_size", "frame_stack", "eval_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}.")
        if self.eval_episodes < 1:
            raise ValueError(f"eval_episodes must be >= 1, got {self.eval_episodes}.")
        if self.checkpoint_every is not None and self.checkpoint_every < 1:
            raise ValueError(
                f"checkpoint_every must be >= 1 (or unset: at every evaluation), got "
                f"{self.checkpoint_every}."
            )

    def learner(self) -> LearnerConfig:
        """The settings of the chosen learner."""
        return getattr(self, self.algo)


OfflineTrainConfig = dataclasses.make_dataclass(
    "OfflineTrainConfig",
    [
        (name, learner.config_class, field(default_factory=learner.config_class))
        for name, learner in ALGORITHMS.items()
    ],
    bases=(TrainSchedule,),
)
OfflineTrainConfig.__module__ = __name__  # where pickle (the workers) and the docs find it
OfflineTrainConfig.__doc__ = """How a learner trains: :class:`TrainSchedule`, and one group of
settings per learner of :data:`~s2p_gym.offline.algorithms.ALGORITHMS`, named as it is (only
the chosen learner's is used).

The same for every run of an experiment; what differs between runs (the task, the seed, the
run folder) comes as arguments of :func:`train`."""


def read_eval_log(path: str | Path) -> list[dict[str, float | None]]:
    """The rows of an ``eval.csv`` as dicts of floats (``None`` for empty cells)."""
    path = Path(path)
    if not path.is_file():
        return []
    with open(path, newline="") as handle:
        return [
            {
                key: (float(value) if value not in ("", "None") else None)
                for key, value in row.items()
            }
            for row in csv.DictReader(handle)
        ]


def _drop_rows_after(path: Path, step: int) -> None:
    """Drops the rows of a CSV log after ``step``: those a crashed run logged after the
    checkpoint it resumes from (all of them for a run starting afresh)."""
    if not path.is_file():
        return
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        columns, rows = reader.fieldnames or [], list(reader)
    kept = [row for row in rows if float(row["step"]) <= step]
    if len(kept) == len(rows):
        return
    with atomic_path(path, overwrite=True) as temp, open(temp, "w", newline="") as handle:
        writer = csv.DictWriter(handle, columns)
        writer.writeheader()
        writer.writerows(kept)


def _real_env_evaluator(
    config: OfflineTrainConfig, task: str, seed: int, image_size: int
) -> Evaluator:
    def evaluate(algorithm: OfflineAlgorithm, step: int) -> dict[str, Any]:
        return evaluate_policy(
            algorithm,
            task,
            episodes=config.eval_episodes,
            seed=evaluation_seed(seed),
            frame_stack=config.frame_stack,
            image_size=image_size,
        )

    return evaluate


def latent_evaluator(config: OfflineTrainConfig, task: str, seed: int, model) -> Evaluator:
    """The real-env evaluator of a learner on the features of ``model`` (a latent model, each
    frame filtered online, or a state encoder, each stack encoded:
    :func:`~s2p_gym.offline.latent_features.acting_policy`), on the same episodes as
    :func:`_real_env_evaluator`'s."""

    def evaluate(algorithm: OfflineAlgorithm, step: int) -> dict[str, Any]:
        policy, frame_stack = acting_policy(model, algorithm)
        return evaluate_policy(
            policy,
            task,
            episodes=config.eval_episodes,
            seed=evaluation_seed(seed),
            frame_stack=frame_stack,
            image_size=model.config.image_size,
        )

    return evaluate


def state_evaluator(config: OfflineTrainConfig, task: str, seed: int) -> Evaluator:
    """The real-env evaluator of a learner on states (the env's ``obs_type="state"``), on the
    same episodes as :func:`_real_env_evaluator`'s."""
    return lambda learner, step: evaluate_state_policy(
        learner, task, config.eval_episodes, evaluation_seed(seed)
    )


def _build_learner(
    config: OfflineTrainConfig, batch_source: BatchSource, seed: int, device: torch.device
) -> OfflineAlgorithm:
    """The learner for the shapes of the batch source's pixels and actions."""
    probe = batch_source.sample(2, np.random.default_rng(seed), config.frame_stack)
    key = next((key for key in ("pixels", "latent") if key in probe), None)
    if key is None:
        raise ValueError(
            "The batch source has neither pixels nor latent features: offline pixel RL needs "
            "one of them (a LatentData gives the latent protocol's)."
        )
    obs_shape = tuple(int(n) for n in probe[key].shape[1:])
    torch.manual_seed(seed)
    algorithm = make_algorithm(
        config.algo, obs_shape, int(probe["action"].shape[-1]), config.learner(), device, seed
    )
    if algorithm.on_latents:
        # A stream of its own: the batches stay those of a learner without standardisation.
        sample_rng = np.random.default_rng([seed, STANDARDIZER_STREAM])
        sample = batch_source.sample(STANDARDIZER_SAMPLE, sample_rng, config.frame_stack)
        algorithm.fit_standardizer(sample["latent"])
    return algorithm


def _checkpoint_writer(
    algorithm: OfflineAlgorithm, rng: np.random.Generator, step: int, update_seconds: float
) -> Callable[[Path], None]:
    """Writes weights, optimiser and RNG states and the counters into a checkpoint folder."""
    return partial(_write_checkpoint, algorithm, rng, step, update_seconds)


def _write_checkpoint(
    algorithm: OfflineAlgorithm,
    rng: np.random.Generator,
    step: int,
    update_seconds: float,
    folder: Path,
) -> None:
    tensors, optimizers = algorithm.tensors()
    random_tensors, random_meta = random_state(algorithm.device, rng)
    tensors |= random_tensors | {"rng.augment": algorithm.augment_generator.get_state()}
    state = {
        "config": asdict(algorithm.config),
        "step": step,
        "update_seconds": update_seconds,
        **random_meta,
        "optimizers": optimizers,
    }
    save_tensors(folder, CHECKPOINT, tensors, state)


def _restore_checkpoint(
    folder: Path, algorithm: OfflineAlgorithm, rng: np.random.Generator
) -> tuple[int, float]:
    """Restores :func:`_checkpoint_writer`'s states; returns the step and the update time."""
    tensors, state = load_tensors(folder, CHECKPOINT)
    algorithm.load_tensors(tensors, state["optimizers"])
    restore_random_state(tensors, state, algorithm.device, rng)
    algorithm.augment_generator.set_state(tensors["rng.augment"])
    return int(state["step"]), float(state["update_seconds"])


def _log_evaluation(run: Run, evaluate: Evaluator, algorithm: OfflineAlgorithm, step: int) -> None:
    result = evaluate(algorithm, step)
    row = {"step": step} | {key: result.get(key) for key in EVAL_HEADER[1:]}
    run.log("eval", {key: "" if value is None else value for key, value in row.items()})
    score = result.get("normalized_score")
    run.write(
        f"step {step}: return {result['return_mean']:.1f} +- {result['return_std']:.1f}"
        + ("" if score is None else f", normalised score {score:.1f}")
    )


def _plot_curve(out: Path, algo: str, seed: int, task: str) -> None:

    rows = read_eval_log(out / "eval.csv")
    if not rows:
        return
    scored = all(row["normalized_score"] is not None for row in rows)
    key, std_key = (
        ("normalized_score", "normalized_std") if scored else ("return_mean", "return_std")
    )
    series = Series(
        f"{algo} seed {seed}",
        [row["step"] for row in rows],
        [row[key] for row in rows],
        std=[row[std_key] for row in rows],
    )
    line_plot(
        out / "curve.png",
        [series],
        title=f"{task}: {algo.upper()} (+- std over eval episodes)",
        xlabel="gradient steps",
        ylabel="normalised score" if scored else "return",
    )


def _summary(rows: list[dict], losses: dict[str, float], updates_per_s: float) -> dict:
    final = rows[-1]
    scores = [row["normalized_score"] for row in rows if row["normalized_score"] is not None]
    return {
        "final_return_mean": final["return_mean"],
        "final_return_std": final["return_std"],
        "final_normalized_score": final["normalized_score"],
        "final_normalized_std": final["normalized_std"],
        "best_normalized_score": max(scores) if scores else None,
        "evaluations": rows,
        "final_losses": losses,
        "updates_per_s": updates_per_s,
    }


def train(
    config: OfflineTrainConfig,
    batch_source: BatchSource,
    run_config: RunConfig,
    task: str,
    seed: int = 0,
    evaluator: Evaluator | None = None,
    metadata: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Trains ``config.algo`` on batches of ``batch_source``; returns the summary.

    Args:
        config: The learner, its settings and the schedule.
        batch_source: Anything with ``sample(batch_size, rng, frame_stack) -> dict``.
        run_config: The run folder (see the module docstring for what it holds), resume flag,
            device and threads.
        task: The task whose real env evaluates the policy and whose scores normalise returns.
        seed: Seeds batch sampling, augmentation, network initialisation and the evaluation
            episodes.
        evaluator: ``(learner, step) -> dict`` with ``return_mean``, ``return_std``,
            ``normalized_score``, ``normalized_std``; default: :func:`evaluate_policy` on the
            task's real env at the data's image size.
        metadata: JSON-able facts about the run (datasets, variant) stored in ``config.json``
            and in the summary.

    Raises:
        FileExistsError: the run folder holds a run and ``run_config.resume`` is off, or a
            finished run without a checkpoint to resume.
    """
    spec = get_task(task)
    run = Run(
        run_config,
        f"{config.algo.upper()} {spec.name}",
        checkpoint_marker=f"{CHECKPOINT}.json",
        autocasts=False,
    )
    if run.checkpoint is None and (run.out / "summary.json").exists():
        raise FileExistsError(
            f"{run.out} holds a finished run without a checkpoint to continue from; choose "
            "another --out."
        )
    distributed.shard_size(config.batch_size)  # a batch the ranks cannot split fails here
    metadata = metadata or {}
    about = {"task": spec.name, "seed": seed, "config": asdict(config), "metadata": metadata}
    if run.is_main:
        write_json(run.out / "config.json", {**about, "run": asdict(run_config)})
    rng = np.random.default_rng(seed)
    algorithm = _build_learner(config, batch_source, seed, run.device)
    if evaluator is None and algorithm.on_latents:
        raise ValueError(
            "A learner on latent features acts through its latent model: pass "
            "evaluator=latent_evaluator(config, task, seed, model)."
        )
    image_size = algorithm.obs_shape[-1]
    evaluate = evaluator or _real_env_evaluator(config, spec.name, seed, image_size)
    checkpoint_every = config.checkpoint_every or config.eval_every

    step, update_seconds = 0, 0.0
    if run.checkpoint is not None:
        step, update_seconds = _restore_checkpoint(run.checkpoint, algorithm, rng)
    run.distribute(algorithm.optimizers.values(), seed, step)
    for log in ("eval", "train") if run.is_main else ():
        _drop_rows_after(run.out / f"{log}.csv", step)

    losses: dict[str, float] = {}
    start = step
    for step in run.steps(config.steps, initial=start):
        tick = time.perf_counter()
        # Every rank draws the same global batch and trains on its own rows of it.
        batch = batch_source.sample(config.batch_size, rng, config.frame_stack)
        losses = algorithm.update(distributed.shard(batch))
        update_seconds += time.perf_counter() - tick
        if not all(math.isfinite(value) for value in losses.values()):
            raise FloatingPointError(f"Non-finite loss at step {step}: {losses}.")
        if step % config.log_every == 0:
            rate = step / max(update_seconds, 1e-9)
            run.postfix(sps=rate, **losses)
            run.log("train", {"step": step, "updates_per_s": rate, **losses})
        if (step % config.eval_every == 0 or run.final_step) and run.is_main:
            _log_evaluation(run, evaluate, algorithm, step)
        if step % checkpoint_every == 0 or run.final_step:
            run.save_checkpoint(step, _checkpoint_writer(algorithm, rng, step, update_seconds))

    if not run.is_main:  # rank 0 evaluates, saves and summarises
        return run.finish({**about, "algo": config.algo, "steps": step})
    rows = read_eval_log(run.out / "eval.csv")
    if not rows or rows[-1]["step"] != step:  # resumed at (or past) its last step
        _log_evaluation(run, evaluate, algorithm, step)
        rows = read_eval_log(run.out / "eval.csv")
    algorithm.save(run.out, "policy", {"step": step, "task": spec.name})
    _plot_curve(run.out, config.algo, seed, spec.name)
    summary = _summary(rows, losses, step / max(update_seconds, 1e-9))
    shapes = {"obs_shape": list(algorithm.obs_shape), "action_dim": algorithm.action_dim}
    return run.finish({**about, "algo": config.algo, "steps": step, **summary, **shapes})
