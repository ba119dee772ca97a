"""``s2p-gym train latent``: pretrain the sequential latent model of the offline-RL protocol.

The paper (section 5, appendix B) trains IQL and CQL in the latent space of a SLAC-style
variational model pretrained on the offline frames (:mod:`s2p_gym.models.latent`). Each step
draws ``batch_size`` windows of ``sequence_length`` consecutive frames (the paper: 8) inside
training episodes, with the actions between them, and takes one Adam step on the negative
ELBO (SLAC: lr 1e-4). Whole episodes are held out (``split.json``); every checkpoint scores
the held-out negative ELBO per frame and the PSNR of the posterior's reconstructions beside
their real frames, logs them to ``log.csv``, and saves a strip (real over reconstructed).

The paper pretrains 300k steps on a GPU; on a CPU a few thousand steps are what a session
affords, and ``--max-minutes`` bounds a run by time.

The run folder (:class:`~s2p_gym.training.run.Run`) holds ``checkpoints/step_<N>/trainer.*``
(model, optimiser, step: ``--resume``), the drop-in model ``latent.safetensors``/``.json``
(``LatentModel.load(out)``), ``split.json``, ``log.csv``, ``samples/`` and ``summary.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from s2p_gym.config import Inline
from s2p_gym.data.episodes import pair_targets, split_episodes
from s2p_gym.data.loader import OfflineData, load_offline_data
from s2p_gym.devices import autocast
from s2p_gym.io import write_json
from s2p_gym.models.latent import LatentArchitecture, LatentModel, LatentModelConfig
from s2p_gym.training import distributed
from s2p_gym.training.run import (
    TRAINER,
    Run,
    RunConfig,
    read_trainer_checkpoint,
    write_trainer_checkpoint,
)

__all__ = ["LatentTrainConfig", "SequenceSampler", "train"]

HOLDOUT_SEQUENCES = 32
"""Held-out windows scored at each checkpoint (the same ones every time)."""


@dataclass
class LatentTrainConfig:
    """Arguments of ``s2p-gym train latent``."""

    dataset: str = "s2p/reacher-easy-random"
    """Minari dataset id (pixels + state observations; only pixels and actions are used)."""
    steps: int = 4000
    """Gradient steps (the paper: 300k, on a GPU; the default fits a CPU budget)."""
    batch_size: int = 16
    """Sequences per step (SLAC: 32)."""
    sequence_length: int = 8
    """Frames per sequence (the paper's tau: 8)."""
    lr: float = 1e-3
    """Adam learning rate (SLAC: 1e-4, at which the posterior collapses within a CPU budget:
    docs/results/offline-rl.md)."""
    holdout_fraction: float = 0.1
    """Share of whole episodes held out for the checkpoints' scores (at least one)."""
    checkpoint_every: int = 250
    """Steps between checkpoints (each scores the held-out sequences)."""
    seed: int = 0
    """Seed of the split, the initialisation and the batches."""
    model: Inline[LatentArchitecture] = field(
        default_factory=lambda: LatentArchitecture(decoder_std=0.1)
    )
    """The latent model (its action size and image side come from the dataset); the decoder's
    std is 0.1, not SLAC's sqrt(0.1): the reconstruction term then outweighs the KL enough
    for the posterior to carry the scene within thousands of steps, not hundreds of
    thousands."""
    run: Inline[RunConfig] = field(
        default_factory=lambda: RunConfig(out="runs/latent/reacher-easy-random")
    )
    """The run folder, resume flag, device, threads and time budget."""

    def __post_init__(self) -> None:
        for name, minimum in (
            ("steps", 1),
            ("batch_size", 1),
            ("sequence_length", 2),
            ("checkpoint_every", 1),
        ):
            if getattr(self, name) < minimum:
                raise ValueError(f"{name} must be >= {minimum}, got {getattr(self, name)}.")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}.")


class SequenceSampler:
    """Windows of consecutive frames inside episodes, with the actions between them.

    ``ends`` are the last frames of every window the episodes allow (a frame with
    ``length - 1`` predecessors in its episode); frame ``f`` and ``f + 1`` are joined by the
    transition whose observation is ``f``.
    """

    def __init__(self, data: OfflineData, episode_starts: np.ndarray, length: int) -> None:
        if data.frames_chw is None:
            raise ValueError("The latent model trains on pixels; this dataset has none.")
        self.data, self.length = data, int(length)
        self.ends = pair_targets(data, episode_starts, predecessors=self.length - 1)
        if len(self.ends) == 0:
            raise ValueError(f"No episode is at least {self.length} frames long.")
        self._transition = np.full(len(data.episode_start), -1, np.int64)
        self._transition[data.obs_index] = np.arange(len(data.obs_index))

    def windows(self, ends: np.ndarray, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """Images ``(B, T, 3, S, S)`` in ``[-1, 1]`` and actions ``(B, T - 1, a)`` of the
        windows ending at ``ends``, on ``device`` (the frames cross as uint8)."""
        frames = ends[:, None] + np.arange(-self.length + 1, 1)[None, :]
        images = torch.from_numpy(self.data.frames_chw[frames]).to(device).float() / 127.5 - 1.0
        actions = torch.from_numpy(self.data.actions[self._transition[frames[:, :-1]]])
        return images, actions.to(device)

    def sample(
        self, count: int, rng: np.random.Generator, device="cpu"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``count`` windows drawn uniformly (under torchrun: this rank's rows of them)."""
        ends = distributed.shard(self.ends[rng.integers(0, len(self.ends), count)])
        return self.windows(ends, device)


def held_out_scores(
    model: LatentModel, images: torch.Tensor, actions: torch.Tensor
) -> tuple[dict, tuple[np.ndarray, np.ndarray]]:
    """Negative ELBO per frame and the PSNR of the posterior-mean reconstructions, and the
    real and reconstructed frames (uint8, sequence after sequence)."""
    from s2p_gym.evaluation.metrics import psnr
    from s2p_gym.models.images import to_uint8_images

    model.eval()
    # The ELBO samples the posterior: the same draw every time, from a stream of its own, so
    # that scoring leaves the training stream (CPU and CUDA) where it was.
    cuda = [images.device] if images.device.type == "cuda" else []
    with torch.no_grad(), torch.random.fork_rng(devices=cuda):
        torch.manual_seed(0)
        result = model.elbo(images, actions)
        latent = model.filter(images, actions)
        reconstruction = model.decode(latent)
    model.train()
    real = to_uint8_images(images.flatten(0, 1))
    decoded = to_uint8_images(reconstruction.flatten(0, 1))
    frames = images.shape[1]
    return {
        "holdout_neg_elbo_per_frame": result["loss"].item() / frames,
        "holdout_kl_per_frame": result["kl"].item() / frames,
        "holdout_psnr": float(psnr(decoded, real).mean()),
    }, (real, decoded)


def _save_strip(path: Path, real: np.ndarray, decoded: np.ndarray, frames: int) -> None:
    """Real frames over their reconstructions, the first held-out window."""
    from PIL import Image

    rows = [np.concatenate(list(images[:frames]), axis=1) for images in (real, decoded)]
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)


def train(config: LatentTrainConfig) -> dict:
    """Trains the latent model of ``config`` in ``config.run.out`` (or resumes it); returns the
    summary (also in ``summary.json``)."""
    from dataclasses import asdict

    run = Run(config.run, "latent", f"{TRAINER}.json")
    distributed.shard_size(config.batch_size)  # a batch the ranks cannot split fails here
    precision = run.precision  # bf16: the convolutions and matmuls; likelihood and KL in float32
    torch.manual_seed(config.seed)
    data = load_offline_data(config.dataset)
    if data.frames is None:
        raise ValueError(f"{config.dataset} stores states only; the latent model needs pixels.")
    train_starts, holdout_starts = split_episodes(data, config.holdout_fraction, config.seed)
    sampler = SequenceSampler(data, train_starts, config.sequence_length)
    holdout = SequenceSampler(data, holdout_starts, config.sequence_length)
    pick = np.linspace(0, len(holdout.ends) - 1, min(HOLDOUT_SEQUENCES, len(holdout.ends)))
    holdout_images, holdout_actions = holdout.windows(holdout.ends[pick.astype(int)], run.device)
    model_config = LatentModelConfig.build(
        config.model, data.actions.shape[1], data.frames_chw.shape[-1]
    )
    model = LatentModel(model_config).to(run.device)
    optimizer = torch.optim.Adam(model.parameters(), config.lr)
    initial = 0
    rng = np.random.default_rng([config.seed, 0])  # the batches
    if run.checkpoint is not None:
        saved = read_trainer_checkpoint(
            run.checkpoint, model, optimizer, rng, run.device, "latent model"
        )
        initial = saved["step"]
    run.distribute([optimizer], config.seed, initial)
    if run.is_main:
        split = {"dataset": config.dataset, "holdout_episode_starts": holdout_starts.tolist()}
        write_json(run.out / "split.json", split)
    losses: dict[str, float] = {}
    scores: dict[str, float] = {}
    for step in run.steps(config.steps, initial=initial):
        images, actions = sampler.sample(config.batch_size, rng, run.device)
        with autocast(run.device, precision):
            result = model.elbo(images, actions)
        optimizer.zero_grad(set_to_none=True)
        result["loss"].backward()
        optimizer.step()
        checkpoint = step % config.checkpoint_every == 0 or run.final_step
        if step % 10 == 0 or checkpoint:  # .item() waits for the GPU: only where shown or kept
            losses = {name: result[name].item() for name in ("loss", "reconstruction", "kl")}
            run.postfix(**losses)
        if checkpoint and run.is_main:
            scores, (real, decoded) = held_out_scores(model, holdout_images, holdout_actions)
            run.save_checkpoint(
                step,
                lambda folder, step=step: write_trainer_checkpoint(
                    folder, model, optimizer, step, asdict(config), rng, run.device
                ),
            )
            model.save(run.out)
            run.log("log", {"step": step, **losses, **scores})
            frames = config.sequence_length
            _save_strip(run.out / "samples" / f"step_{step:07d}.png", real, decoded, frames)
            run.write(
                f"step {step}: held-out -ELBO {scores['holdout_neg_elbo_per_frame']:.1f} per "
                f"frame, reconstruction PSNR {scores['holdout_psnr']:.2f} dB"
            )
    summary = {"losses": losses, **scores, "latent_dim": model_config.latent_dim}
    return run.finish({**summary, "precision": precision})
