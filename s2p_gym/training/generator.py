"""``s2p-gym train generator``: fit I_t = G(s_t, I_{t-1}) on an offline pixel dataset.

Read top to bottom: the config, the data split (whole episodes held out), the unrolled chains,
then :func:`train`.

Each step trains on ``batch_size`` chains of ``unroll`` recurrent steps: a chain starts from a
real frame I_{t-K} and feeds each generated frame to the next step,
``Î_{t-K+k} = G(s_{t-K+k}, Î_{t-K+k-1})``, with the loss on all K frames backpropagated
through the chain. ``--unroll 1`` is the paper's teacher forcing (the real I_{t-1} in). Teacher
forcing never shows the model its own outputs, so at inference, where each output is the next
input, errors compound (ghost limbs, a smeared floor); unrolled chains train exactly the
recurrence that ``generate`` and ``s2p-gym evaluate generator`` run.

The default model is the paper's architecture made narrower for CPUs (w 128 wide, 16 to 128
channels, MAT hidden 32: 1.7M parameters at 64 px); ``--w-dim 512 --base-channels 32
--max-channels 256 --mat-hidden 64`` gives the wider one for a GPU.

Loss (paper, section 3.1): ``l1 * L1 + perceptual * L_VGG + adversarial * L_hinge``; without
local VGG19 weights the perceptual term is replaced by pix2pixHD's discriminator feature
matching (logged). ``l2 * MSE`` (ours, off by default) is the squared pixel error PSNR scores.
Defaults differ from the paper's (Adam 2e-4, batch 16 teacher-forced pairs,
mapping lr multiplier 0.01, 30 epochs, 128 px on a GPU) in length and size (a few thousand
steps at the dataset's 64 px), in the 6-step chains (3 x 6 = 18 frames a step), in the mapping
lr multiplier (1.0, see ``GeneratorConfig.mapping_lr_multiplier``) and in bfloat16 autocast
where the hardware supports it (2x faster on an AMX CPU). The paper's recipe is
``--unroll 1 --batch-size 16 --mapping-lr-multiplier 0.01 --precision fp32``.

Every checkpoint also scores recurrent generation on a few held-out episodes (PSNR after
``holdout_eval_horizon`` steps from real frames, next to copying the previous real frame):
``log.csv`` and ``curve.png`` show how it goes while the run trains.

The output folder holds ``generator.safetensors``/``.json`` (load with
``S2PGenerator.load(out)``), ``trainer.*`` (discriminator, optimisers, step and a copy of the
generator's weights: ``--resume``), ``split.json`` (the held-out episodes), ``log.csv``,
``curve.png`` and ``samples/step_*.png``. ``--init-from RUN`` starts a new run from another
run's weights with its own schedule (fine-tuning, e.g. longer chains at a lower lr).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from s2p_gym.checkpoint import (
    load_tensors,
    module_state_from_tensors,
    module_to_tensors,
    optimizer_from_tensors,
    optimizer_to_tensors,
    save_tensors,
)
from s2p_gym.data.episodes import pair_targets, split_episodes
from s2p_gym.data.loader import OfflineData, load_offline_data, other_build_warning
from s2p_gym.devices import autocast, resolve_device, resolve_precision
from s2p_gym.evaluation.generator_quality import read_split, trained_on_builds
from s2p_gym.io import append_csv_row, write_json

if TYPE_CHECKING:  # the plot module loads lazily, at the first curve
    from s2p_gym.plot import Series

_PRECISION_CHOICES = ("auto", "fp32", "bf16")


@dataclass
class GeneratorTrainConfig:
    """Arguments of ``s2p-gym train generator``."""

    dataset: str = "s2p/reacher-easy-random"
    """Minari dataset id (pixels + state observations)."""
    out: str = "runs/generator/reacher-easy-random"
    """Output folder (checkpoints, split, log, sample grids)."""
    steps: int = 4000
    """Gradient steps (the paper trains 30 epochs of 50k frames: ~94k steps of 16 frames)."""
    batch_size: int = 3
    """Chains per step; each chain is ``unroll`` frames (paper: 16 pairs, ``unroll`` 1)."""
    unroll: int = 6
    """Recurrent steps per chain, backpropagated through (1: the paper's teacher forcing)."""
    lr: float = 2e-4
    """Adam learning rate of generator and discriminator (paper: 2e-4)."""
    lr_decay_steps: int = 0
    """Decay both learning rates linearly over the last N of ``steps`` (the last step runs at
    ``lr / N``); 0 keeps them constant."""
    mapping_lr_multiplier: float = 1.0
    """Learning-rate multiplier of the mapping network (StyleGAN and the paper: 0.01, which
    leaves the mapping at its random initialisation over a CPU budget)."""
    precision: str = "auto"
    """``fp32``, ``bf16`` (autocast) or ``auto``: bf16 where the CPU/GPU has it in hardware."""
    image_size: int = 0
    """Side of the generated frames; 0 uses the dataset's."""
    l1_weight: float = 10.0
    """Weight of the pixel L1 loss (images in ``[-1, 1]``)."""
    l2_weight: float = 0.0
    """Weight of the pixel mean squared error (images in ``[-1, 1]``), the loss PSNR measures.
    L1's gradient has the same size at every pixel however small its error, so the many
    nearly right background pixels outvote the few badly drawn body pixels, and under
    uncertainty its optimum, the per-pixel median, drops a thin limb altogether; the squared
    error weighs each pixel by its error and its optimum is the mean. Not in the paper (0)."""
    perceptual_weight: float = 10.0
    """Weight of the VGG19 perceptual loss (when weights exist locally)."""
    adversarial_weight: float = 1.0
    """Weight of the hinge adversarial loss; 0 trains without discriminators."""
    feature_matching_weight: float = 10.0
    """Weight of discriminator feature matching, the perceptual fallback without VGG."""
    discriminator_norm: str = "none"
    """Normalisation after the discriminators' inner convs: ``none`` (spectral norm alone) or
    ``instance`` (spectral norm then instance norm, SPADE's ``spectralinstance``)."""
    vgg_weights: str = ""
    """Path of VGG19 ImageNet weights (.safetensors or .pth); empty: torchvision's cache."""
    self_conditioning: float = 0.0
    """With ``unroll`` 1: share of each batch conditioned on the generator's own (detached)
    output for I_{t-1} instead of the real frame (scheduled sampling). 0 is the paper's
    teacher forcing; unrolled chains supersede it."""
    holdout_fraction: float = 0.1
    """Share of whole episodes held out for evaluation (at least one)."""
    w_dim: int = 128
    """Width of the latent w of the mapping network (StyleGAN: 512)."""
    base_channels: int = 16
    """Channels of the last generator block (doubling towards the first)."""
    max_channels: int = 128
    """Cap on the channels of the first blocks."""
    mat_hidden: int = 32
    """Hidden channels of MAT's shared feature extractor (SPADE: 128)."""
    modulation: str = "mat"
    """``mat`` (state + previous image) or ``sat`` (state only, ablation)."""
    positional_encoding: bool = True
    """Positional encoding of the states (False: ablation)."""
    pe_frequencies: int = 10
    """Frequencies ``2^k pi``, ``k = 0..L-1``, of the positional encoding (paper: 10)."""
    image_encoder: bool = False
    """Also encode I_{t-1} into the first feature map (paper section 3.1)."""
    output_blend: bool = False
    """Composite the output with I_{t-1} through a learned mask (not in the paper; see
    ``GeneratorConfig.output_blend``)."""
    checkpoint_every: int = 500
    """Steps between checkpoints (each also scores the held-out episodes)."""
    holdout_eval_episodes: int = 3
    """Held-out episodes scored at each checkpoint (0: none)."""
    holdout_eval_horizon: int = 25
    """Recurrent steps from a real frame before the frame that is scored."""
    sample_every: int = 500
    """Steps between sample grids of held-out frames."""
    seed: int = 0
    """Seed of the split, the initialisation and the batches."""
    device: str = "auto"
    """``auto`` (CUDA when present), ``cpu`` or ``cuda``."""
    threads: int = 0
    """Torch CPU threads; 0 leaves torch's default."""
    resume: bool = False
    """Continue the run in ``out`` instead of refusing to overwrite it."""
    init_from: str = ""
    """Start a new run from the weights of another run folder (generator and discriminators;
    optimisers, step and schedule start afresh): fine-tuning, e.g. with longer ``unroll``
    chains at a lower ``lr``. That run's architecture and held-out episodes must match these
    arguments. A resumed run ignores it (its own checkpoint already holds the weights)."""

    def __post_init__(self) -> None:
        at_least = {
            "steps": 1,
            "batch_size": 1,
            "unroll": 1,
            "lr_decay_steps": 0,
            "checkpoint_every": 1,
            "sample_every": 1,
            "holdout_eval_episodes": 0,
            "holdout_eval_horizon": 1,
            "pe_frequencies": 0,
        }
        for name, minimum in at_least.items():
            if getattr(self, name) < minimum:
                raise ValueError(f"{name} must be >= {minimum}, got {getattr(self, name)}.")
        if self.lr_decay_steps > self.steps:
            raise ValueError(
                f"lr_decay_steps ({self.lr_decay_steps}) must be <= steps ({self.steps}): the "
                "decay runs over the last lr_decay_steps steps."
            )
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}.")
        for name in ("l1_weight", "l2_weight", "adversarial_weight"):
            weight = getattr(self, name)
            if not (math.isfinite(weight) and weight >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {weight}.")
        if self.l1_weight == self.l2_weight == self.adversarial_weight == 0:
            raise ValueError(
                "l1_weight, l2_weight and adversarial_weight are all 0: nothing would train the "
                "generator. Give at least one of them a positive weight."
            )
        if not 0 <= self.self_conditioning <= 1:
            raise ValueError(f"self_conditioning must be in [0, 1], got {self.self_conditioning}.")
        if self.self_conditioning > 0 and self.unroll > 1:
            raise ValueError(
                "self_conditioning works on teacher-forced pairs only: pass --unroll 1 with it "
                "(unrolled chains already condition on the generator's own frames)."
            )
        from s2p_gym.models.discriminator import DISCRIMINATOR_NORMS

        if self.discriminator_norm not in DISCRIMINATOR_NORMS:
            raise ValueError(
                f"discriminator_norm must be one of {DISCRIMINATOR_NORMS}, got "
                f"{self.discriminator_norm!r}."
            )
        if self.precision not in _PRECISION_CHOICES:
            raise ValueError(
                f"precision must be one of {_PRECISION_CHOICES}, got {self.precision!r}."
            )

    def generator_config(self, state_dim: int, image_size: int):
        """The :class:`GeneratorConfig` these arguments train."""
        from s2p_gym.models.generator import GeneratorConfig

        return GeneratorConfig(
            state_dim=state_dim,
            image_size=image_size,
            w_dim=self.w_dim,
            base_channels=self.base_channels,
            max_channels=self.max_channels,
            mat_hidden=self.mat_hidden,
            modulation=self.modulation,
            positional_encoding=self.positional_encoding,
            pe_frequencies=self.pe_frequencies,
            image_encoder=self.image_encoder,
            output_blend=self.output_blend,
            mapping_lr_multiplier=self.mapping_lr_multiplier,
        )

    def learning_rate(self, step: int) -> float:
        """The learning rate of gradient step ``step`` (0-based), after the linear decay."""
        if self.lr_decay_steps == 0:
            return self.lr
        return self.lr * min(1.0, max(0.0, (self.steps - step) / self.lr_decay_steps))


def chain_indices(chain_ends: np.ndarray, unroll: int) -> np.ndarray:
    """``(B, unroll + 1)`` frame indices of the chains ending at ``chain_ends``: column 0 is the
    real start frame, columns 1.. the frames generated (and scored) in order."""
    return chain_ends[:, None] + np.arange(-unroll, 1)


def chain_batch(
    data: OfflineData, chains: np.ndarray, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Tensors of the chains of :func:`chain_indices`: the states and real frames of the
    generated steps, chain-major (``(B * K, ns)``, ``(B * K, 3, S, S)``: chain 0's K steps,
    then chain 1's...), as :func:`unrolled_frames` flattens its output, and the ``(B, 3, S, S)``
    real start frames."""
    from s2p_gym.models.images import to_model_images

    targets = chains[:, 1:].reshape(-1)
    state = torch.from_numpy(data.states[targets]).to(device)
    real = to_model_images(data.frames[targets]).to(device)
    first = to_model_images(data.frames[chains[:, 0]]).to(device)
    return state, real, first


def unrolled_frames(
    generator: torch.nn.Module, states: torch.Tensor, first: torch.Tensor
) -> torch.Tensor:
    """Recurrent generation with gradients: ``(B, K, ns)`` states and the ``(B, 3, S, S)``
    start frames -> ``(B, K, 3, S, S)``, step ``k`` conditioned on the output of step ``k-1``.

    Gradients flow through every step, so a step's loss also trains the earlier steps to leave
    it an image it can work from (backpropagation through time).
    """
    previous, frames = first, []
    for k in range(states.shape[1]):
        previous = generator(states[:, k], previous)
        frames.append(previous)
    return torch.stack(frames, dim=1)


def _self_condition(generator, data, index, prev, share: float, rng) -> torch.Tensor:
    """Replaces the real I_{t-1} of a ``share`` of the batch by G(s_{t-1}, I_{t-2}).

    Only pairs whose I_{t-1} has a predecessor in the same episode qualify; the generated
    frame is detached, so the step still trains one generator application.
    """
    from s2p_gym.models.images import to_model_images

    eligible = (index - 1) != data.episode_start[index - 1]
    chosen = np.flatnonzero(eligible & (rng.random(len(index)) < share))
    if len(chosen) == 0:
        return prev
    previous = index[chosen] - 1
    with torch.no_grad():
        states = torch.from_numpy(data.states[previous]).to(prev.device)
        before = to_model_images(data.frames[previous - 1]).to(prev.device)
        generated = generator(states, before)
    prev = prev.clone()
    prev[torch.from_numpy(chosen).to(prev.device)] = generated
    return prev


def _sample_grid(generator, data, targets, path: Path, device) -> None:
    """Rows of held-out examples: previous real frame | real frame | generated frame."""
    from PIL import Image

    from s2p_gym.models.images import to_model_images, to_uint8_images

    generator.eval()  # no spectral-norm power iteration (nor any state change) for a picture
    with torch.inference_mode():
        states = torch.from_numpy(data.states[targets]).to(device)
        prev = to_model_images(data.frames[targets - 1]).to(device)
        generated = to_uint8_images(generator(states, prev))
    generator.train()
    rows = [
        np.concatenate([data.frames[t - 1], data.frames[t], g], axis=1)
        for t, g in zip(targets, generated, strict=True)
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)


def holdout_scores(generator, data: OfflineData, episode_starts, horizon: int) -> dict:
    """Mean PSNR of ``horizon``-step recurrent rollouts from real frames of the given
    episodes (one start every ``horizon`` frames), and of copying the previous real frame;
    empty when no episode is longer than ``horizon`` frames.

    Float32 ``generate``, as ``s2p-gym evaluate generator``: the figure does not depend on the
    training precision.
    """
    from s2p_gym.evaluation.generator_quality import fixed_horizon_rollouts
    from s2p_gym.evaluation.metrics import psnr

    generated, copied = [], []
    for start in episode_starts:
        length = int(np.sum(data.episode_start == start))
        frames = data.frames[start : start + length]
        states = data.states[start : start + length]
        t0, last = fixed_horizon_rollouts(generator, frames, states, horizon, horizon)
        if len(t0):  # an episode of at most ``horizon`` frames has no such rollout
            generated.append(psnr(last, frames[t0 + horizon]))
            copied.append(psnr(frames[t0 + horizon - 1], frames[t0 + horizon]))
    if not generated:
        return {}
    return {
        f"holdout_psnr_h{horizon}": float(np.mean(np.concatenate(generated))),
        f"copy_prev_psnr_h{horizon}": float(np.mean(np.concatenate(copied))),
    }


def holdout_curve_series(
    log_path: Path, horizon: int, label: str, step_offset: int = 0
) -> Series | None:
    """The held-out PSNR column of a run's ``log.csv`` as a plot :class:`Series` (steps shifted
    by ``step_offset``, the copy-previous-frame baseline as its reference), or None when the
    log has no held-out scores at ``horizon``."""
    import csv

    from s2p_gym.plot import Series

    column, baseline = f"holdout_psnr_h{horizon}", f"copy_prev_psnr_h{horizon}"
    with open(log_path, newline="") as handle:
        rows = [row for row in csv.DictReader(handle) if row.get(column)]
    if not rows:
        return None
    return Series(
        label=label,
        x=[int(row["step"]) + step_offset for row in rows],
        y=[float(row[column]) for row in rows],
        reference=float(rows[-1][baseline]),
    )


def run_start_step(run: Path) -> int:
    """Where a run's own steps start in its lineage: 0 for a fresh run; for one begun with
    ``--init-from``, the step its source run had reached (and so on up the chain), so the
    curves of a run and of its fine-tunes join up on one step axis."""
    run, seen, offset = Path(run), set(), 0
    while True:
        source = json.loads((run / "trainer.json").read_text())["config"].get("init_from")
        if not source or run.resolve() in seen:
            return offset
        seen.add(run.resolve())
        run = Path(source)
        offset += json.loads((run / "trainer.json").read_text())["step"]


def plot_holdout_curve(log_path: Path, horizon: int, path: Path) -> None:
    """``curve.png``: held-out PSNR against the step, copying the previous frame dashed."""
    from s2p_gym.plot import line_plot

    series = holdout_curve_series(log_path, horizon, f"generator, {horizon} recurrent steps")
    if series is None:
        return
    line_plot(
        path,
        [series],
        title="Held-out PSNR while training (dashed: copy the previous real frame)",
        xlabel="gradient step",
        ylabel="PSNR (dB)",
    )


def _check_compatible(
    run: Path,
    expected,
    split: dict,
    saved_split: dict,
    action: str,
    discriminator_norm: str | None = None,
) -> None:
    """Refuses to ``action`` (resume, start from) a run whose saved generator has another
    architecture (loading its weights into another config would change the function silently,
    or fail half-way), whose discriminators were normalised otherwise than ``discriminator_norm``
    (None: the new run has no discriminators to load; the weights would load without error,
    as instance norm has no parameters, into another function), or whose held-out episodes
    would change (another dataset, seed or holdout fraction: the generator would then have
    trained on episodes that evaluation reports as held out). ``saved_split`` is the run's
    split.json (empty when it has none)."""
    from s2p_gym.models.generator import GeneratorConfig

    if not (run / "trainer.json").is_file():
        raise FileNotFoundError(
            f"Cannot {action} {run}: it holds no generator run (no trainer.json). Pass the "
            "folder a `s2p-gym train generator --out` wrote."
        )
    saved = GeneratorConfig.from_dict(json.loads((run / "generator.json").read_text())["config"])
    differ = {
        name: (value, getattr(expected, name))
        for name, value in saved.to_dict().items()
        if getattr(expected, name) != value
    }
    saved_trainer = json.loads((run / "trainer.json").read_text())["config"]
    # Runs saved before the option existed had spectral norm alone.
    saved_norm = saved_trainer.get("discriminator_norm", "none")
    if discriminator_norm is not None and saved_norm != discriminator_norm:
        differ["discriminator_norm"] = (saved_norm, discriminator_norm)
    if differ:
        details = ", ".join(f"{k}: saved {a!r}, asked {b!r}" for k, (a, b) in differ.items())
        raise ValueError(
            f"Cannot {action} {run}: its generator differs from these arguments ({details}). "
            "Pass the run's own model arguments, or train into a new --out."
        )
    keys = ("dataset", "holdout_episode_starts")
    if saved_split and any(saved_split.get(key) != split[key] for key in keys):
        raise ValueError(
            f"Cannot {action} {run}: these arguments hold out other episodes than the run "
            f"did ({run / 'split.json'}). Pass the run's own --dataset, --seed and "
            "--holdout-fraction, or train into a new --out."
        )


def _load_run_weights(
    run: Path, generator: torch.nn.Module, discriminator: torch.nn.Module | None
) -> tuple[dict[str, torch.Tensor], dict]:
    """Loads the generator (and discriminators, when both sides have them) of the run folder
    ``run``; returns its trainer tensors and metadata (optimisers, step)."""
    tensors, saved = load_tensors(run, "trainer")
    # The trainer file carries its own copy of the generator's weights: both files are written
    # atomically but one after the other, and a crash between the two would pair a newer
    # generator.safetensors with older optimiser moments and step. Runs saved before that copy
    # existed load generator.safetensors.
    own_copy = module_state_from_tensors(tensors, "generator")
    generator.load_state_dict(own_copy or load_tensors(run, "generator")[0])
    # A run may add the discriminators later (an L1-only start): they then start fresh.
    if discriminator is not None and "d_opt" in saved:
        discriminator.load_state_dict(module_state_from_tensors(tensors, "d"))
    return tensors, saved


def train_step(
    config: GeneratorTrainConfig,
    generator: torch.nn.Module,
    generator_optimizer: torch.optim.Optimizer,
    discriminator: torch.nn.Module | None,
    discriminator_optimizer: torch.optim.Optimizer | None,
    perceptual: torch.nn.Module | None,
    state: torch.Tensor,
    real: torch.Tensor,
    first: torch.Tensor,
    precision: str,
) -> dict[str, float]:
    """One generator update (after one discriminator update, when there are discriminators) on
    ``batch_size`` chains; returns the losses.

    ``state`` and ``real`` hold the chains' ``batch_size * unroll`` frames chain-major,
    ``first`` the ``batch_size`` real start frames (all on the models' device).
    """
    from s2p_gym.models.losses import feature_matching_loss, hinge_d_loss, hinge_g_loss

    device = first.device
    losses: dict[str, float] = {}
    chain_states = state.view(config.batch_size, config.unroll, -1)
    with autocast(device, precision):
        fake = unrolled_frames(generator, chain_states, first).flatten(0, 1)

    if discriminator is not None:
        # Discriminator: hinge loss on real vs detached generated frames.
        with autocast(device, precision):
            real_scores = discriminator(state, real)
            fake_scores = discriminator(state, fake.detach())
        d_loss = hinge_d_loss(real_scores, fake_scores)
        discriminator_optimizer.zero_grad(set_to_none=True)
        d_loss.backward()
        discriminator_optimizer.step()
        losses["d"] = d_loss.item()

    fake32 = fake.float()  # one float32 copy of the bf16 frames for both pixel losses
    l1 = F.l1_loss(fake32, real)
    squared_error = F.mse_loss(fake32, real)
    g_loss = config.l1_weight * l1 + config.l2_weight * squared_error
    losses["l1"] = l1.item()
    losses["l2"] = squared_error.item()
    if discriminator is not None:
        with autocast(device, precision):
            fake_outputs = discriminator(state, fake)
        adversarial_loss = hinge_g_loss(fake_outputs)
        g_loss = g_loss + config.adversarial_weight * adversarial_loss
        losses["adv"] = adversarial_loss.item()
        if perceptual is None:
            with torch.no_grad(), autocast(device, precision):
                real_outputs = discriminator(state, real)
            matching = feature_matching_loss(real_outputs, fake_outputs)
            g_loss = g_loss + config.feature_matching_weight * matching
            losses["fm"] = matching.item()
    if perceptual is not None:
        with autocast(device, precision):
            perceptual_loss = perceptual(fake, real)
        g_loss = g_loss + config.perceptual_weight * perceptual_loss
        losses["vgg"] = perceptual_loss.item()
    generator_optimizer.zero_grad(set_to_none=True)
    g_loss.backward()
    generator_optimizer.step()
    return losses


def train(config: GeneratorTrainConfig) -> dict:
    """Trains the generator of ``config``; returns the final losses and throughput."""
    from s2p_gym.models.discriminator import MultiScaleDiscriminator
    from s2p_gym.models.generator import S2PGenerator
    from s2p_gym.models.losses import PerceptualLoss

    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    device = resolve_device(config.device)
    precision = resolve_precision(config.precision, device)
    out = Path(config.out)
    resuming = (out / "trainer.json").exists()
    if resuming and not config.resume:
        raise FileExistsError(f"{out} holds a generator run; pass --resume to continue it.")
    out.mkdir(parents=True, exist_ok=True)

    data = load_offline_data(config.dataset)
    if data.frames is None:
        raise ValueError(f"{config.dataset} stores states only; the generator needs pixels.")
    image_size = config.image_size or data.frames.shape[1]
    data = data.resized(image_size)
    train_starts, holdout_starts = split_episodes(data, config.holdout_fraction, config.seed)
    train_pairs = pair_targets(data, train_starts)
    train_targets = pair_targets(data, train_starts, predecessors=config.unroll)
    holdout_targets = pair_targets(data, holdout_starts)
    if len(train_targets) == 0:
        raise ValueError(
            f"No training episode of {config.dataset} is longer than --unroll {config.unroll}."
        )
    split = {
        "dataset": config.dataset,
        "holdout_episode_starts": holdout_starts.tolist(),
        "train_pairs": len(train_pairs),
        "holdout_pairs": len(holdout_targets),
    }
    model_config = config.generator_config(data.states.shape[1], image_size)
    discriminator_norm = config.discriminator_norm if config.adversarial_weight > 0 else None
    source = out if resuming else Path(config.init_from) if config.init_from else None
    trained_on: list[list[str] | None] = []
    if source is not None:
        action = "resume" if resuming else "start from"
        saved_split = read_split(source) or {}
        _check_compatible(source, model_config, split, saved_split, action, discriminator_norm)
        trained_on = trained_on_builds(saved_split)
        warning = other_build_warning(str(source), config.dataset, trained_on, data.requirements)
        if warning:
            warnings.warn(warning, stacklevel=2)
    # Every build of the dataset these weights train on, the run's only fingerprint of its
    # data: the simulator versions that made the episodes.
    if list(data.requirements) not in trained_on:
        trained_on = [*trained_on, list(data.requirements)]
    split["trained_on_requirements"] = trained_on
    write_json(out / "split.json", split)
    generator = S2PGenerator(model_config)
    train_states = data.states[train_pairs]
    state_mean, state_std = train_states.mean(axis=0), train_states.std(axis=0)
    generator.set_state_statistics(state_mean, state_std)
    generator.to(device)
    generator_optimizer = torch.optim.Adam(generator.parameters(), config.lr, betas=(0.5, 0.999))

    adversarial = config.adversarial_weight > 0
    perceptual = PerceptualLoss.from_local(config.vgg_weights or None)
    if perceptual is not None:
        perceptual = perceptual.to(device)
    discriminator = discriminator_optimizer = None
    if adversarial:
        discriminator = MultiScaleDiscriminator(
            data.states.shape[1], base_channels=32, norm=config.discriminator_norm
        )
        discriminator.set_state_statistics(state_mean, state_std)
        discriminator.to(device)
        discriminator_optimizer = torch.optim.Adam(
            discriminator.parameters(), config.lr, betas=(0.5, 0.999)
        )
    optimizers = [o for o in (generator_optimizer, discriminator_optimizer) if o is not None]

    step = 0
    if resuming:
        tensors, saved = _load_run_weights(out, generator, discriminator)
        optimizer_from_tensors(generator_optimizer, "g_opt", tensors, saved["g_opt"])
        if discriminator is not None and "d_opt" in saved:
            optimizer_from_tensors(discriminator_optimizer, "d_opt", tensors, saved["d_opt"])
        step = saved["step"]
    elif config.init_from:
        _load_run_weights(Path(config.init_from), generator, discriminator)

    rng = np.random.default_rng([config.seed, step])
    sample_targets = holdout_targets[np.linspace(0, len(holdout_targets) - 1, 4).astype(int)]
    eval_starts = holdout_starts[: config.holdout_eval_episodes]
    log_path = out / "log.csv"
    losses: dict[str, float] = {}
    frames_per_step = config.batch_size * config.unroll
    start, start_step = time.perf_counter(), step
    progress = tqdm(total=config.steps, initial=step, desc="generator", unit="step")
    while step < config.steps:
        for optimizer in optimizers:
            for group in optimizer.param_groups:
                group["lr"] = config.learning_rate(step)
        chains = chain_indices(
            train_targets[rng.integers(0, len(train_targets), config.batch_size)], config.unroll
        )
        state, real, first = chain_batch(data, chains, device)
        if config.self_conditioning > 0:  # unroll == 1: the chain end is the single target
            first = _self_condition(
                generator, data, chains[:, 1], first, config.self_conditioning, rng
            )
        losses = train_step(
            config,
            generator,
            generator_optimizer,
            discriminator,
            discriminator_optimizer,
            perceptual,
            state,
            real,
            first,
            precision,
        )
        step += 1

        progress.update(1)
        images_per_s = (step - start_step) * frames_per_step / (time.perf_counter() - start)
        if step % 10 == 0:
            progress.set_postfix(
                img_s=f"{images_per_s:.0f}", **{k: f"{v:.3f}" for k, v in losses.items()}
            )
        if step % config.sample_every == 0 or step == config.steps:
            _sample_grid(
                generator, data, sample_targets, out / "samples" / f"step_{step:07d}.png", device
            )
        if step % config.checkpoint_every == 0 or step == config.steps:
            generator.save(out)
            tensors, g_meta = optimizer_to_tensors(generator_optimizer, "g_opt")
            tensors |= module_to_tensors(generator, "generator")
            meta = {
                "step": step,
                "config": asdict(config),
                "g_opt": g_meta,
                "precision": precision,
                "perceptual": "vgg19" if perceptual is not None else "feature_matching",
            }
            if discriminator is not None:
                tensors |= module_to_tensors(discriminator, "d")
                d_tensors, meta["d_opt"] = optimizer_to_tensors(discriminator_optimizer, "d_opt")
                tensors |= d_tensors
            save_tensors(out, "trainer", tensors, meta)
            row = {"step": step, "images_per_s": f"{images_per_s:.1f}"}
            row |= {"lr": config.learning_rate(step - 1)} | dict(sorted(losses.items()))
            scores = holdout_scores(generator, data, eval_starts, config.holdout_eval_horizon)
            if scores:
                row |= scores
                progress.write(
                    f"step {step}: held-out PSNR after {config.holdout_eval_horizon} recurrent "
                    f"steps {scores[f'holdout_psnr_h{config.holdout_eval_horizon}']:.2f} dB "
                    f"(copy previous frame "
                    f"{scores[f'copy_prev_psnr_h{config.holdout_eval_horizon}']:.2f})"
                )
            append_csv_row(log_path, list(row), list(row.values()))
            plot_holdout_curve(log_path, config.holdout_eval_horizon, out / "curve.png")
    progress.close()
    elapsed = time.perf_counter() - start
    summary = {
        "steps": step,
        "losses": losses,
        "images_per_s": (step - start_step) * frames_per_step / max(elapsed, 1e-9),
        "train_seconds": elapsed,
        "precision": precision,
        "perceptual": "vgg19" if perceptual is not None else "feature_matching",
        "device": str(device),
        "parameters": sum(p.numel() for p in generator.parameters()),
    }
    write_json(out / "train_summary.json", summary)
    return summary
