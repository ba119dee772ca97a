"""Training one offline learner on any batch source, with evaluation on the real env.

``batch_source`` is anything with ``sample(batch_size, rng, frame_stack) -> dict`` in the
layout of :meth:`s2p_gym.data.loader.OfflineData.sample`: an ``OfflineData`` of real or
synthetic transitions, or a sampler mixing both. :func:`train` leaves in ``out_dir``:

- ``eval.csv``: ``step, return_mean, return_std, normalized_score, normalized_std`` after
  every ``eval_every`` gradient steps (the real env, ``eval_episodes`` episodes);
- ``train.csv``: the losses every ``log_every`` steps;
- ``curve.png``: normalised score (raw return for tasks without reference scores) against
  gradient steps;
- ``policy.safetensors`` + ``policy.json``: the final learner (reload with
  :func:`s2p_gym.offline.algorithms.load_algorithm`);
- ``checkpoint/``: networks, optimisers, RNG states and counters, replaced in one rename at
  every ``checkpoint_every`` steps; ``resume=True`` continues from it bit for bit;
- ``summary.json``: written last, so its presence means the run finished.
"""

from __future__ import annotations

import csv
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from tqdm import tqdm

from s2p_gym.checkpoint import (
    load_tensors,
    recover_interrupted_swap,
    save_tensors,
    swap_directory,
)
from s2p_gym.devices import resolve_device
from s2p_gym.io import append_csv_row, atomic_path, write_json
from s2p_gym.offline.algorithms import ALGORITHMS, Hyper, OfflineAlgorithm, make_algorithm
from s2p_gym.offline.evaluation import evaluate_policy
from s2p_gym.tasks import get_task

__all__ = [
    "BatchSource",
    "EVAL_HEADER",
    "OfflineTrainConfig",
    "read_eval_log",
    "resolve_device",
    "train",
]

EVAL_HEADER = ["step", "return_mean", "return_std", "normalized_score", "normalized_std"]

Evaluator = Callable[[OfflineAlgorithm, int], dict[str, Any]]


class BatchSource(Protocol):
    """What :func:`train` samples from (``OfflineData``, a mixing sampler, ...)."""

    def sample(
        self, batch_size: int, rng: np.random.Generator, frame_stack: int = 3
    ) -> dict[str, np.ndarray]: ...


@dataclass
class OfflineTrainConfig:
    """Arguments of one offline training run (the data come separately, as a batch source)."""

    task: str = "reacher-easy"
    """Task of the table: its real env evaluates the policy and its scores normalise returns."""
    algo: str = "iql"
    """Learner: ``bc``, ``iql`` or ``cql``."""
    steps: int = 100_000
    """Gradient steps."""
    batch_size: int = 128
    """Transitions per gradient step (paper: 128)."""
    lr_q: float = 3e-4
    """Adam learning rate of encoder, critics and value (paper: 3e-4; BC: encoder and actor)."""
    lr_pi: float = 1e-4
    """Adam learning rate of the actor (paper: 1e-4)."""
    hidden: int = 256
    """Width of the two hidden layers of every MLP. The paper uses 1024; 256 is a CPU default
    (pass 1024 on a GPU to follow the paper)."""
    feature_dim: int = 50
    """Size of the pixel encoder's feature (DrQ: 50)."""
    encoder_channels: int = 32
    """Channels of each of the encoder's four stride-2 convolutions."""
    gamma: float = 0.99
    """Discount."""
    tau: float = 0.005
    """Polyak rate of the target critics."""
    expectile: float = 0.7
    """IQL: expectile of the value regression."""
    temperature: float = 3.0
    """IQL: inverse temperature beta of the advantage weights (clipped at ``max_weight``)."""
    max_weight: float = 100.0
    """IQL: clip of the advantage weights."""
    cql_alpha: float = 1.0
    """CQL: weight of the conservative logsumexp penalty (fixed)."""
    cql_actions: int = 10
    """CQL: sampled actions per state for each of the penalty's three proposals."""
    initial_entropy: float = 0.1
    """CQL: initial SAC entropy temperature."""
    frame_stack: int = 3
    """Frames per observation (the loader's and the evaluation's stacking)."""
    augment: bool = True
    """DrQ random shift (pad 4, random crop) of the training observations."""
    eval_every: int = 10_000
    """Gradient steps between evaluations on the real env (and at the last step)."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
    checkpoint_every: int = 0
    """Gradient steps between resumable checkpoints (0: at every evaluation)."""
    log_every: int = 1_000
    """Gradient steps between rows of ``train.csv``."""
    seed: int = 0
    """Seed of batch sampling, augmentation, network initialisation and evaluation episodes."""
    device: str = "auto"
    """Torch device: ``auto`` takes CUDA when available, the CPU otherwise."""
    threads: int = 1
    """Torch CPU threads."""
    resume: bool = False
    """Continue from the checkpoint in the output folder instead of refusing to overwrite it."""

    def hyper(self) -> Hyper:
        """The learner's hyperparameters (the fields shared with :class:`Hyper`)."""
        return Hyper(**{f.name: getattr(self, f.name) for f in fields(Hyper)})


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


def _truncate_eval_log(path: Path, step: int) -> None:
    """Drops rows after ``step``: an evaluation logged after the checkpoint resumed from."""
    rows = read_eval_log(path)
    kept = [row for row in rows if row["step"] is not None and row["step"] <= step]
    if len(kept) == len(rows):
        return
    with atomic_path(path, overwrite=True) as temp, open(temp, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(EVAL_HEADER)
        for row in kept:
            values = ["" if row.get(k) is None else row[k] for k in EVAL_HEADER[1:]]
            writer.writerow([int(row["step"]), *values])


def _default_evaluator(config: OfflineTrainConfig, image_size: int) -> Evaluator:
    def evaluate(algorithm: OfflineAlgorithm, step: int) -> dict[str, Any]:
        # The same episodes at every evaluation of a seed (a less noisy curve), and the same
        # across variants of one seed (a paired comparison).
        return evaluate_policy(
            algorithm,
            config.task,
            episodes=config.eval_episodes,
            seed=1_000_000 + 1000 * config.seed,
            frame_stack=config.frame_stack,
            image_size=image_size,
        )

    return evaluate


def _plot_curve(out: Path, config: OfflineTrainConfig) -> None:
    from s2p_gym.plot import Series, line_plot

    rows = read_eval_log(out / "eval.csv")
    if not rows:
        return
    scored = all(row["normalized_score"] is not None for row in rows)
    key, std_key = (
        ("normalized_score", "normalized_std") if scored else ("return_mean", "return_std")
    )
    series = Series(
        f"{config.algo} seed {config.seed}",
        [row["step"] for row in rows],
        [row[key] for row in rows],
        std=[row[std_key] for row in rows],
    )
    line_plot(
        out / "curve.png",
        [series],
        title=f"{config.task}: {config.algo.upper()} (+- std over eval episodes)",
        xlabel="gradient steps",
        ylabel="normalised score" if scored else "return",
    )


def train(
    config: OfflineTrainConfig,
    batch_source: BatchSource,
    out_dir: str | Path,
    evaluator: Evaluator | None = None,
    progress: bool = True,
    metadata: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Trains ``config.algo`` on batches of ``batch_source``; returns the summary.

    Args:
        config: The run's arguments.
        batch_source: Anything with ``sample(batch_size, rng, frame_stack) -> dict``.
        out_dir: Output folder (see the module docstring for what it holds).
        evaluator: ``(learner, step) -> dict`` with ``return_mean``, ``return_std``,
            ``normalized_score``, ``normalized_std``; default: :func:`evaluate_policy` on the
            task's real env at the data's image size.
        progress: Show a tqdm bar.
        metadata: JSON-able facts about the run (datasets, variant) stored beside the config
            in ``config.json`` and in the summary.

    Raises:
        FileExistsError: ``out_dir`` holds a run and ``config.resume`` is False.
    """
    if config.algo not in ALGORITHMS:
        raise ValueError(f"Unknown algo {config.algo!r}; choose one of {', '.join(ALGORITHMS)}.")
    if config.steps < 1 or config.eval_every < 1:
        raise ValueError("steps and eval_every must be >= 1.")
    spec = get_task(config.task)
    torch.set_num_threads(config.threads)
    device = resolve_device(config.device)
    out = Path(out_dir)
    checkpoint_dir = out / "checkpoint"
    recover_interrupted_swap(checkpoint_dir)
    started = (checkpoint_dir / "learner.json").exists() or (out / "summary.json").exists()
    if started and not config.resume:
        raise FileExistsError(f"{out} holds an offline training run; pass --resume to continue.")
    if config.resume and (out / "summary.json").exists() and not checkpoint_dir.exists():
        raise FileExistsError(f"{out} holds a finished run without a checkpoint to resume.")
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "config.json", {**asdict(config), "metadata": metadata or {}})

    rng = np.random.default_rng(config.seed)
    probe = batch_source.sample(2, np.random.default_rng(config.seed), config.frame_stack)
    if "pixels" not in probe:
        raise ValueError("The batch source has no pixels: offline pixel RL needs pixel data.")
    obs_shape = tuple(int(n) for n in probe["pixels"].shape[1:])
    action_dim = int(probe["action"].shape[-1])
    torch.manual_seed(config.seed)
    algorithm = make_algorithm(
        config.algo, obs_shape, action_dim, config.hyper(), device, seed=config.seed
    )
    evaluate = evaluator or _default_evaluator(config, obs_shape[-1])
    checkpoint_every = config.checkpoint_every or config.eval_every
    eval_log, train_log = out / "eval.csv", out / "train.csv"

    step, update_seconds = 0, 0.0
    if config.resume and (checkpoint_dir / "learner.json").exists():
        tensors, saved = load_tensors(checkpoint_dir, "learner")
        algorithm.load_tensors(tensors, saved["optimizers"])
        step, update_seconds = int(saved["step"]), float(saved["update_seconds"])
        rng.bit_generator.state = saved["rng"]
        torch.set_rng_state(tensors["rng.torch"])
        algorithm.augment_generator.set_state(tensors["rng.augment"])
        if device.type == "cuda" and "rng.cuda" in tensors:
            torch.cuda.set_rng_state(tensors["rng.cuda"], device)
        _truncate_eval_log(eval_log, step)

    def checkpoint() -> None:
        tensors, optimizers = algorithm.tensors()
        tensors["rng.torch"] = torch.get_rng_state()
        tensors["rng.augment"] = algorithm.augment_generator.get_state()
        if device.type == "cuda":
            tensors["rng.cuda"] = torch.cuda.get_rng_state(device)
        staging = checkpoint_dir.with_name("checkpoint.tmp")
        shutil.rmtree(staging, ignore_errors=True)
        state = {
            "config": asdict(config),
            "step": step,
            "update_seconds": update_seconds,
            "rng": rng.bit_generator.state,
            "optimizers": optimizers,
        }
        save_tensors(staging, "learner", tensors, state)
        # Weights, optimiser and RNG states, and the step go together in one rename.
        swap_directory(staging, checkpoint_dir)

    def run_evaluation() -> dict[str, Any]:
        result = evaluate(algorithm, step)
        row = [step] + [result.get(k) for k in EVAL_HEADER[1:]]
        append_csv_row(eval_log, EVAL_HEADER, ["" if v is None else v for v in row])
        return result

    losses: dict[str, float] = {}
    bar = tqdm(
        total=config.steps,
        initial=step,
        desc=f"{config.algo.upper()} {spec.name}",
        unit="step",
        disable=not progress,
    )
    while step < config.steps:
        tick = time.perf_counter()
        batch = batch_source.sample(config.batch_size, rng, config.frame_stack)
        losses = algorithm.update(batch)
        update_seconds += time.perf_counter() - tick
        step += 1
        bar.update(1)
        if not all(math.isfinite(v) for v in losses.values()):
            raise FloatingPointError(f"Non-finite loss at step {step}: {losses}.")
        if step % config.log_every == 0:
            rate = step / max(update_seconds, 1e-9)
            bar.set_postfix(sps=f"{rate:.1f}", **{k: f"{v:.3g}" for k, v in losses.items()})
            append_csv_row(
                train_log, ["step", "updates_per_s", *losses], [step, rate, *losses.values()]
            )
        if step % config.eval_every == 0 or step == config.steps:
            result = run_evaluation()
            score = result.get("normalized_score")
            bar.write(
                f"step {step}: return {result['return_mean']:.1f} +- {result['return_std']:.1f}"
                + ("" if score is None else f", normalised score {score:.1f}")
            )
        if step % checkpoint_every == 0 or step == config.steps:
            checkpoint()
    bar.close()

    rows = read_eval_log(eval_log)
    if not rows or rows[-1]["step"] != step:
        run_evaluation()  # a resumed run whose step count was already reached
        rows = read_eval_log(eval_log)
    algorithm.save(out, "policy", {"step": step, "task": spec.name})
    _plot_curve(out, config)
    final = rows[-1]
    scores = [row["normalized_score"] for row in rows if row["normalized_score"] is not None]
    summary = {
        "task": spec.name,
        "algo": config.algo,
        "seed": config.seed,
        "steps": step,
        "final_return_mean": final["return_mean"],
        "final_return_std": final["return_std"],
        "final_normalized_score": final["normalized_score"],
        "final_normalized_std": final["normalized_std"],
        "best_normalized_score": max(scores) if scores else None,
        "evaluations": rows,
        "final_losses": losses,
        "updates_per_s": step / max(update_seconds, 1e-9),
        "device": str(device),
        "obs_shape": list(obs_shape),
        "action_dim": action_dim,
        "config": asdict(config),
        "metadata": metadata or {},
    }
    write_json(out / "summary.json", summary)
    return summary
