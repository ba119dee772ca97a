"""``s2p-gym train state-encoder``: learn to read the state from a frame stack.

The cheaper of the two representations the offline learners can train in on pixels
(:mod:`s2p_gym.models.state_encoder`; the other is the SLAC-style latent model). Each step
draws ``batch_size`` frames of training episodes, stacks each with its ``frame_stack - 1``
predecessors as the loader does (the episode's first frame repeated before it starts), and
takes one Adam step on the squared error to the frame's standardised state (with
``--periodic-angles``, the task's unbounded hinge angles as sine and cosine). Whole episodes
are held out (``split.json``); every checkpoint scores the held-out frames' squared error and
each target's R^2 (1: the component is read exactly; 0: no better than its mean), logged to
``log.csv``.

The run folder (:class:`~s2p_gym.training.run.Run`) holds ``checkpoints/step_<N>/trainer.*``
(model, optimiser, step: ``--resume``), the drop-in model ``state_encoder.safetensors``/
``.json`` (``StateEncoder.load(out)``; pass the folder as ``experiment --latent-model``),
``split.json``, ``log.csv`` and ``summary.json``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from s2p_gym.config import Inline
from s2p_gym.data.episodes import split_episodes
from s2p_gym.data.ids import DatasetId
from s2p_gym.data.loader import OfflineData, load_offline_data
from s2p_gym.io import write_json
from s2p_gym.models.state_encoder import (
    StateEncoder,
    StateEncoderArchitecture,
    StateEncoderConfig,
)
from s2p_gym.tasks import get_task
from s2p_gym.training import distributed
from s2p_gym.training.run import (
    TRAINER,
    Run,
    RunConfig,
    read_trainer_checkpoint,
    write_trainer_checkpoint,
)

__all__ = ["StateEncoderTrainConfig", "held_out_scores", "train"]

HOLDOUT_FRAMES = 2048
"""Held-out frames scored at each checkpoint (the same ones every time, spread evenly)."""
_SCORE_BATCH = 256
_CONSTANT_VARIANCE = 1e-12  # of a standardised component: it did not move over the frames


@dataclass
class StateEncoderTrainConfig:
    """Arguments of ``s2p-gym train state-encoder``."""

    dataset: str = "s2p/reacher-easy-random"
    """Minari dataset id (pixels + state observations: the frames are the input, the states
    the target)."""
    steps: int = 3000
    """Gradient steps."""
    batch_size: int = 64
    """Frame stacks per step."""
    lr: float = 1e-3
    """Adam learning rate."""
    holdout_fraction: float = 0.1
    """Share of whole episodes held out for the checkpoints' scores (at least one)."""
    checkpoint_every: int = 500
    """Steps between checkpoints (each scores the held-out frames)."""
    seed: int = 0
    """Seed of the split, the initialisation and the batches."""
    model: Inline[StateEncoderArchitecture] = field(default_factory=StateEncoderArchitecture)
    """The encoder (its frame side and state size come from the dataset)."""
    run: Inline[RunConfig] = field(
        default_factory=lambda: RunConfig(out="runs/state-encoder/{dataset}")
    )
    """The run folder (``{dataset}``: the dataset's name), resume flag, device, threads and
    time budget."""

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}.")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}.")
        if not 0 < self.holdout_fraction < 1:
            raise ValueError(f"holdout_fraction must be in (0, 1), got {self.holdout_fraction}.")


def _unbounded_angles(config: StateEncoderTrainConfig) -> tuple[int, ...]:
    """The task's unbounded hinge angles where the encoder predicts them periodically."""
    if not config.model.periodic_angles:
        return ()
    try:
        task = DatasetId.from_id_or_folder(config.dataset).task
    except ValueError as error:
        raise ValueError(
            f"--periodic-angles reads the task's unbounded angles from an s2p dataset id or "
            f"folder; {config.dataset!r} is neither ({error})."
        ) from None
    return get_task(task).unbounded_angles


def episode_frames(data: OfflineData, episode_starts: np.ndarray) -> np.ndarray:
    """Every frame of the episodes that start at ``episode_starts``."""
    return np.flatnonzero(np.isin(data.episode_start, episode_starts))


@torch.no_grad()
def held_out_scores(encoder: StateEncoder, data: OfflineData, frames: np.ndarray) -> dict:
    """The squared error to the targets over ``frames`` (standardised state, periodic angles
    as sine and cosine: :meth:`StateEncoder.targets`) and each target's R^2 (NaN for one
    constant over ``frames``, which has no variance to explain; the mean and the lowest leave
    it out)."""
    was_training = encoder.training
    encoder.eval()
    predictions = []
    for chunk in np.array_split(frames, max(1, -(-len(frames) // _SCORE_BATCH))):
        stacks = data.stack_frames(chunk, encoder.config.frame_stack)
        predictions.append(encoder.encode(stacks).cpu())
    encoder.train(was_training)
    predicted = torch.cat(predictions).double()
    target = encoder.targets(torch.from_numpy(data.states[frames]).to(encoder.state_mean.device))
    target = target.cpu().double()
    squared = (predicted - target) ** 2
    variance = target.var(0, unbiased=False)
    moving = variance > _CONSTANT_VARIANCE
    r2 = torch.where(
        moving, 1.0 - squared.mean(0) / variance.clamp_min(_CONSTANT_VARIANCE), float("nan")
    )
    return {
        "holdout_mse": float(squared.mean()),
        "holdout_r2_mean": float(r2[moving].mean()) if moving.any() else float("nan"),
        "holdout_r2_min": float(r2[moving].min()) if moving.any() else float("nan"),
        "holdout_r2": [round(float(value), 4) for value in r2],
    }


def train(config: StateEncoderTrainConfig) -> dict:
    """Trains the state encoder of ``config`` in its run folder (or resumes it); returns the
    summary (also in ``summary.json``)."""
    dataset_name = config.dataset.rstrip("/").split("/")[-1]
    run = Run(
        config.run.filled(dataset=dataset_name), "state encoder", f"{TRAINER}.json", autocasts=False
    )
    distributed.shard_size(config.batch_size)  # a batch the ranks cannot split fails here
    torch.manual_seed(config.seed)
    data = load_offline_data(config.dataset)
    if data.frames_chw is None:
        raise ValueError(
            f"{config.dataset} stores states only; the state encoder reads frames. Use the "
            "pixel dataset of the same id (without -states)."
        )
    train_starts, holdout_starts = split_episodes(data, config.holdout_fraction, config.seed)
    train_frames = episode_frames(data, train_starts)
    holdout = episode_frames(data, holdout_starts)
    holdout = holdout[
        np.linspace(0, len(holdout) - 1, min(HOLDOUT_FRAMES, len(holdout))).astype(int)
    ]
    model_config = StateEncoderConfig.build(
        config.model, data.frames_chw.shape[-1], data.states.shape[1], _unbounded_angles(config)
    )
    model = StateEncoder(model_config)
    model.set_statistics(data.states[train_frames])
    model = model.to(run.device)
    optimizer = torch.optim.Adam(model.parameters(), config.lr)
    initial, loss = 0, float("nan")
    rng = np.random.default_rng([config.seed, 0])  # the batches
    if run.checkpoint is not None:
        saved = read_trainer_checkpoint(
            run.checkpoint, model, optimizer, rng, run.device, "encoder"
        )
        initial, loss = saved["step"], saved["loss"]
    run.distribute([optimizer], config.seed, initial)
    if run.is_main:
        split = {"dataset": config.dataset, "holdout_episode_starts": holdout_starts.tolist()}
        write_json(run.out / "split.json", split)
    # A resumed run with no step left reports the scores of the model it holds.
    scores = held_out_scores(model, data, holdout) if initial >= config.steps else {}
    for step in run.steps(config.steps, initial=initial):
        frames = distributed.shard(
            train_frames[rng.integers(0, len(train_frames), config.batch_size)]
        )
        stacks = data.stack_frames(frames, model_config.frame_stack)
        target = model.targets(torch.from_numpy(data.states[frames]).to(run.device))
        batch_loss = F.mse_loss(model.encode(stacks), target)
        optimizer.zero_grad(set_to_none=True)
        batch_loss.backward()
        optimizer.step()
        checkpoint = step % config.checkpoint_every == 0 or run.final_step
        if step % 10 == 0 or checkpoint:
            loss = batch_loss.item()
            run.postfix(loss=loss)
        if checkpoint and run.is_main:
            scores = held_out_scores(model, data, holdout)
            run.save_checkpoint(
                step,
                lambda folder, step=step, loss=loss: write_trainer_checkpoint(
                    folder, model, optimizer, step, asdict(config), rng, run.device, loss=loss
                ),
            )
            model.save(run.out)
            per_component = {f"r2_{i}": value for i, value in enumerate(scores["holdout_r2"])}
            logged = {key: value for key, value in scores.items() if key != "holdout_r2"}
            run.log("log", {"step": step, "loss": loss, **logged, **per_component})
            run.write(
                f"step {step}: held-out squared error {scores['holdout_mse']:.3f} "
                f"(standardised), R^2 mean {scores['holdout_r2_mean']:.3f}, "
                f"lowest {scores['holdout_r2_min']:.3f}"
            )
    return run.finish({"loss": loss, **scores, "latent_dim": model_config.latent_dim})
