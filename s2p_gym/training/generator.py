"""``s2p-gym train generator``: fit I_t = G(s_t, I_{t-1}) on an offline pixel dataset.

Read top to bottom: the config, the chains a step trains on, the held-out scores and sample
grids, :class:`GeneratorTrainer` (the models, their optimisers and one update), the run folder's
checkpoints and the checks before its weights are reused, then :func:`train`.

Each step trains on ``batch_size`` chains of ``unroll`` recurrent steps: a chain starts from a
real frame I_{t-K} and feeds each generated frame to the next step,
``Î_{t-K+k} = G(s_{t-K+k}, Î_{t-K+k-1})``, with the loss on all K frames backpropagated
through the chain. ``--unroll 1`` is the paper's teacher forcing (the real I_{t-1} in). Teacher
forcing never shows the model its own outputs, so at inference, where each output is the next
input, errors compound (ghost limbs, a smeared floor); unrolled chains train exactly the
recurrence that ``generate`` and ``s2p-gym evaluate generator`` run.

Loss: ``l1 * L1 + l2 * MSE + perceptual * L_VGG + adversarial * L_hinge + feature_matching *
L_FM``, each term on only when its weight is positive, so a run is the same on every machine;
the paper's (section 3.1) is ``10 L1 + 10 L_VGG + 1 L_hinge``. The VGG term needs VGG19
ImageNet weights on disk (nothing is downloaded) and is refused without them; pix2pixHD's
discriminator feature matching is the term that needs none.

The defaults are our body-map generator, sized for a CPU: the narrower architecture of
:class:`~s2p_gym.models.generator.GeneratorArchitecture` with ``pose_maps``, ``image_encoder``
and ``image_skips`` (:data:`BODY_MAPS`), the squared pixel error alone (an adversarial term
keeps limbs sharp where their place is uncertain; body maps give that place),
a few thousand steps at the dataset's resolution, 3 chains of 6 steps (18 frames a step), the
mapping network learning at the full rate and bfloat16 autocast where the hardware has it.
The paper's architecture and loss are ``--no-pose-maps --no-image-encoder --no-image-skips
--l1-weight 10 --l2-weight 0 --perceptual-weight 10 --adversarial-weight 1`` (VGG19 weights
on disk; ``--feature-matching-weight 10`` in place of the VGG term without them); its training
recipe (Adam 2e-4, 16 teacher-forced pairs a step, mapping lr multiplier 0.01, 30 epochs at
128 px) adds ``--unroll 1 --batch-size 16 --mapping-lr-multiplier 0.01 --precision fp32``, its
width ``--w-dim 512 --base-channels 32 --max-channels 256 --mat-hidden 64`` (docs/design.md
says why the defaults differ).

Every checkpoint also scores recurrent generation on a few held-out episodes (PSNR after
``holdout_eval_horizon`` steps from real frames, next to copying the previous real frame):
``log.csv`` and ``curve.png`` show how a run goes while it trains.

The run folder (``--out``, a :class:`~s2p_gym.training.run.Run`) holds
``checkpoints/step_<N>/trainer.*`` (generator, discriminators, optimisers, step: ``--resume``),
the drop-in model ``generator.safetensors``/``.json`` (``S2PGenerator.load(out)``),
``split.json`` (the held-out episodes), ``log.csv``, ``curve.png``, ``samples/step_*.png`` and,
once finished, ``summary.json``. ``--init-from RUN`` starts a new run from another run's
weights with its own schedule (fine-tuning, e.g. longer chains at a lower lr).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from s2p_gym.checkpoint import (
    load_tensors,
    module_state_from_tensors,
    module_to_tensors,
    optimizer_from_tensors,
    optimizer_to_tensors,
    random_state,
    restore_random_state,
    save_tensors,
)
from s2p_gym.config import Inline
from s2p_gym.data.episodes import pair_targets, split_episodes
from s2p_gym.data.ids import dataset_name
from s2p_gym.data.loader import OfflineData, load_offline_data, other_build_warning
from s2p_gym.devices import autocast
from s2p_gym.envs.body_geometry import env_for_dataset
from s2p_gym.envs.camera_geometry import camera_positions, fit_floor_camera
from s2p_gym.evaluation.generator_quality import (
    fixed_horizon_rollouts,
    read_split,
    trained_on_builds,
)
from s2p_gym.evaluation.metrics import psnr
from s2p_gym.io import write_json
from s2p_gym.models.discriminator import (
    DISCRIMINATOR_NORMS,
    DiscriminatorNorm,
    MultiScaleDiscriminator,
)
from s2p_gym.models.floor import FloorCamera
from s2p_gym.models.generator import GeneratorArchitecture, GeneratorConfig, S2PGenerator
from s2p_gym.models.images import to_model_images, to_uint8_images
from s2p_gym.models.losses import PerceptualLoss, feature_matching_loss, hinge_d_loss, hinge_g_loss
from s2p_gym.plot import Series, line_plot
from s2p_gym.training import distributed
from s2p_gym.training.keypoints import body_geom_count, fit_keypoints
from s2p_gym.training.run import Run, RunConfig, latest_checkpoint

TRAINER = "trainer"
"""Name of a checkpoint's files, ``trainer.safetensors``/``.json``: models, optimisers, step."""
CHECKPOINT_MARKER = f"{TRAINER}.json"
DISCRIMINATOR_CHANNELS = 32
"""Channels of the discriminators' first conv (pix2pixHD: 64), narrower for CPUs."""
LOSS_WEIGHTS = (
    "l1_weight",
    "l2_weight",
    "perceptual_weight",
    "adversarial_weight",
    "feature_matching_weight",
)
"""The weights of the generator loss's terms (each term is computed only when positive)."""
BODY_MAPS = {"pose_maps": True, "image_encoder": True, "image_skips": True}
"""The architecture options of a new run by default: the paper's generator conditioned on
body maps, with U-Net skips (docs/design.md, "Body maps")."""


@dataclass
class GeneratorTrainConfig:
    """Arguments of ``s2p-gym train generator``."""

    dataset: str = "s2p/reacher-easy-random"
    """Minari dataset id (pixels + state observations)."""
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
    image_size: int | None = None
    """Side of the generated frames; unset: the dataset's."""
    l1_weight: float = 0.0
    """Weight of the pixel L1 loss (images in ``[-1, 1]``; the paper: 10)."""
    l2_weight: float = 10.0
    """Weight of the pixel mean squared error (images in ``[-1, 1]``), the loss PSNR measures.
    L1's gradient has the same size at every pixel however small its error, so the many
    nearly right background pixels outvote the few badly drawn body pixels, and under
    uncertainty its optimum, the per-pixel median, drops a thin limb altogether; the squared
    error weighs each pixel by its error and its optimum is the mean. Not in the paper (0)."""
    perceptual_weight: float = 0.0
    """Weight of the VGG19 perceptual loss (the paper: 10); needs VGG19 weights on disk
    (``vgg_weights`` or torchvision's cache), refused without them."""
    adversarial_weight: float = 0.0
    """Weight of the hinge adversarial loss (the paper: 1); 0 trains without discriminators."""
    feature_matching_weight: float = 0.0
    """Weight of pix2pixHD's discriminator feature matching, a perceptual term without
    pretrained weights; needs the discriminators (``adversarial_weight`` > 0)."""
    discriminator_norm: DiscriminatorNorm = "none"
    """Normalisation after the discriminators' inner convs: ``none`` (spectral norm alone) or
    ``instance`` (spectral norm then instance norm, SPADE's ``spectralinstance``)."""
    vgg_weights: str | None = None
    """Path of VGG19 ImageNet weights (.safetensors or .pth); unset: torchvision's cache."""
    self_conditioning: float = 0.0
    """With ``unroll`` 1: share of each batch conditioned on the generator's own (detached)
    output for I_{t-1} instead of the real frame (scheduled sampling). 0 is the paper's
    teacher forcing; unrolled chains supersede it."""
    holdout_fraction: float = 0.1
    """Share of whole episodes held out for evaluation (at least one)."""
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
    init_from: str | None = None
    """Start a new run from the weights of another run folder (generator and discriminators;
    optimisers, step and schedule start afresh): fine-tuning, e.g. with longer ``unroll``
    chains at a lower ``lr``. That run's architecture and held-out episodes must match these
    arguments. A resumed run ignores it (its own checkpoint already holds the weights)."""
    keypoint_steps: int = 4000
    """Adam steps of the keypoint network's fit before training (``pose_maps``)."""
    model: Inline[GeneratorArchitecture] = field(
        default_factory=lambda: GeneratorArchitecture(**BODY_MAPS)
    )
    """The generator's architecture (its state size and image side come from the dataset)."""
    run: Inline[RunConfig] = field(
        default_factory=lambda: RunConfig(out="runs/generator/{dataset}")
    )
    """The run folder, resume flag, device and threads."""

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
            "keypoint_steps": 1,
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
        for name in LOSS_WEIGHTS:
            weight = getattr(self, name)
            if not (math.isfinite(weight) and weight >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {weight}.")
        if self.l1_weight == self.l2_weight == self.adversarial_weight == 0:
            raise ValueError(
                "l1_weight, l2_weight and adversarial_weight are all 0: nothing would train the "
                "generator. Give at least one of them a positive weight."
            )
        if self.feature_matching_weight > 0 and self.adversarial_weight == 0:
            raise ValueError(
                "feature_matching_weight matches the discriminators' features, and "
                "adversarial_weight 0 trains none: give --adversarial-weight a positive weight, "
                "or drop --feature-matching-weight."
            )
        if not 0 <= self.self_conditioning <= 1:
            raise ValueError(f"self_conditioning must be in [0, 1], got {self.self_conditioning}.")
        if self.self_conditioning > 0 and self.unroll > 1:
            raise ValueError(
                "self_conditioning works on teacher-forced pairs only: pass --unroll 1 with it "
                "(unrolled chains already condition on the generator's own frames)."
            )
        if self.discriminator_norm not in DISCRIMINATOR_NORMS:
            raise ValueError(
                f"discriminator_norm must be one of {DISCRIMINATOR_NORMS}, got "
                f"{self.discriminator_norm!r}."
            )

    def generator_config(
        self,
        state_dim: int,
        image_size: int,
        body_geoms: int = 0,
        floor_camera: FloorCamera | None = None,
    ) -> GeneratorConfig:
        """The :class:`GeneratorConfig` these arguments train on the given data."""
        return GeneratorConfig.build(self.model, state_dim, image_size, body_geoms, floor_camera)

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
    data: OfflineData, chains: np.ndarray, device: torch.device, cameras: np.ndarray | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Tensors of the chains of :func:`chain_indices`: the states and real frames of the
    generated steps, chain-major (``(B * K, ns)``, ``(B * K, 3, S, S)``: chain 0's K steps,
    then chain 1's...), as :func:`unrolled_frames` flattens its output, the ``(B, 3, S, S)``
    real start frames, and (given every frame's ``cameras (F, 2)``, for floor maps) the
    generated steps' cameras ``(B * K, 2)`` (else None)."""
    targets = chains[:, 1:].reshape(-1)
    state = torch.from_numpy(data.states[targets]).to(device)
    # uint8 crosses to the device, a quarter of the float32 bytes, and is converted there.
    real = to_model_images(torch.from_numpy(data.frames[targets]).to(device))
    first = to_model_images(torch.from_numpy(data.frames[chains[:, 0]]).to(device))
    camera = None if cameras is None else torch.from_numpy(cameras[targets]).to(device)
    return state, real, first, camera


def unrolled_frames(
    generator: torch.nn.Module,
    states: torch.Tensor,
    first: torch.Tensor,
    cameras: torch.Tensor | None = None,
) -> torch.Tensor:
    """Recurrent generation with gradients: ``(B, K, ns)`` states (with floor maps, their
    ``(B, K, 2)`` cameras) and the ``(B, 3, S, S)`` start frames -> ``(B, K, 3, S, S)``, step
    ``k`` conditioned on the output of step ``k-1``.

    Gradients flow through every step, so a step's loss also trains the earlier steps to leave
    it an image it can work from (backpropagation through time).
    """
    previous, frames = first, []
    for k in range(states.shape[1]):
        camera = None if cameras is None else cameras[:, k]
        previous = generator(states[:, k], previous, camera)
        frames.append(previous)
    return torch.stack(frames, dim=1)


def _self_condition(generator, data, index, prev, share: float, rng) -> torch.Tensor:
    """Replaces the real I_{t-1} of a ``share`` of the batch by G(s_{t-1}, I_{t-2}).

    Only pairs whose I_{t-1} has a predecessor in the same episode qualify; the generated
    frame is detached, so the step still trains one generator application.
    """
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


def _sample_grid(generator, data, targets, path: Path, device, cameras=None) -> None:
    """Rows of held-out examples: previous real frame | real frame | generated frame."""
    from PIL import Image

    generator.eval()  # no spectral-norm power iteration (nor any state change) for a picture
    with torch.inference_mode():
        states = torch.from_numpy(data.states[targets]).to(device)
        prev = to_model_images(data.frames[targets - 1]).to(device)
        camera = None if cameras is None else torch.from_numpy(cameras[targets]).to(device)
        generated = to_uint8_images(generator(states, prev, camera))
    generator.train()
    rows = [
        np.concatenate([data.frames[t - 1], data.frames[t], g], axis=1)
        for t, g in zip(targets, generated, strict=True)
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)


def holdout_scores(
    generator, data: OfflineData, episode_starts, horizon: int, cameras=None
) -> dict:
    """Mean PSNR of ``horizon``-step recurrent rollouts from real frames of the given
    episodes (one start every ``horizon`` frames), and of copying the previous real frame;
    empty when no episode is longer than ``horizon`` frames.

    Float32 ``generate``, as ``s2p-gym evaluate generator``: the figure does not depend on the
    training precision.
    """
    generated, copied = [], []
    for start in episode_starts:
        length = int(np.sum(data.episode_start == start))
        frames = data.frames[start : start + length]
        states = data.states[start : start + length]
        camera = None if cameras is None else cameras[start : start + length]
        t0, last = fixed_horizon_rollouts(generator, frames, states, horizon, horizon, camera)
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


def plot_holdout_curve(log_path: Path, horizon: int, path: Path) -> None:
    """``curve.png``: held-out PSNR against the step, copying the previous frame dashed."""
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


class GeneratorTrainer:
    """The models and optimisers of one run, and its update (SPADE's ``Pix2PixTrainer``).

    ``discriminator`` None trains without the adversarial and feature-matching terms,
    ``perceptual`` None without the VGG term. Both optimisers are Adam at ``config.lr`` with
    betas (0.5, 0.999) (pix2pixHD, SPADE).
    """

    def __init__(
        self,
        config: GeneratorTrainConfig,
        generator: torch.nn.Module,
        discriminator: torch.nn.Module | None,
        perceptual: torch.nn.Module | None,
        precision: str,
    ) -> None:
        self.config, self.precision = config, precision
        self.generator, self.discriminator, self.perceptual = generator, discriminator, perceptual
        self.generator_optimizer = torch.optim.Adam(
            generator.parameters(), config.lr, betas=(0.5, 0.999)
        )
        self.discriminator_optimizer = (
            None
            if discriminator is None
            else torch.optim.Adam(discriminator.parameters(), config.lr, betas=(0.5, 0.999))
        )

    @property
    def optimizers(self) -> list[torch.optim.Optimizer]:
        """The optimisers of the run (the discriminators' when there are any)."""
        return [o for o in (self.generator_optimizer, self.discriminator_optimizer) if o]

    @property
    def loss_weights(self) -> dict[str, float]:
        """The terms this trainer's loss is made of, by weight name (the positive ones)."""
        weights = {name: getattr(self.config, name) for name in LOSS_WEIGHTS}
        return {name: weight for name, weight in weights.items() if weight > 0}

    def set_learning_rate(self, lr: float) -> None:
        """Sets the learning rate of every optimiser."""
        for optimizer in self.optimizers:
            for group in optimizer.param_groups:
                group["lr"] = lr

    def step(
        self,
        state: torch.Tensor,
        real: torch.Tensor,
        first: torch.Tensor,
        camera: torch.Tensor | None = None,
    ) -> dict:
        """One discriminator update (when there are discriminators), then one generator update,
        on the chains of ``first`` (``batch_size``, or this rank's share of it under torchrun);
        returns the losses by name.

        ``state`` and ``real`` hold the chains' ``batch_size * unroll`` frames chain-major,
        ``first`` the ``batch_size`` real start frames (all on the models' device); with floor
        maps, ``camera`` the chains' cameras, chain-major as ``state``.
        """
        chain_states = state.view(first.shape[0], self.config.unroll, -1)
        chain_cameras = None if camera is None else camera.view(first.shape[0], -1, 2)
        with autocast(first.device, self.precision):
            fake = unrolled_frames(self.generator, chain_states, first, chain_cameras)
            fake = fake.flatten(0, 1)
        losses = {}
        if self.discriminator is not None:
            losses["d"] = self._discriminator_step(state, real, fake.detach())
        g_loss, generator_losses = self._generator_loss(state, real, fake)
        self.generator_optimizer.zero_grad(set_to_none=True)
        g_loss.backward()
        self.generator_optimizer.step()
        return losses | generator_losses

    def _discriminator_step(self, state, real, fake) -> float:
        """Hinge loss on real against (detached) generated frames, one Adam step."""
        with autocast(real.device, self.precision):
            real_scores = self.discriminator(state, real)
            fake_scores = self.discriminator(state, fake)
        d_loss = hinge_d_loss(real_scores, fake_scores)
        self.discriminator_optimizer.zero_grad(set_to_none=True)
        d_loss.backward()
        self.discriminator_optimizer.step()
        return d_loss.item()

    def _generator_loss(self, state, real, fake) -> tuple[torch.Tensor, dict[str, float]]:
        """The weighted generator loss of the module docstring, and its terms by name."""
        config, device, precision = self.config, real.device, self.precision
        fake32 = fake.float()  # one float32 copy of the bf16 frames for both pixel losses
        l1, squared_error = F.l1_loss(fake32, real), F.mse_loss(fake32, real)
        g_loss = config.l1_weight * l1 + config.l2_weight * squared_error
        losses = {"l1": l1.item(), "l2": squared_error.item()}
        if self.discriminator is not None:
            with autocast(device, precision):
                fake_outputs = self.discriminator(state, fake)
            adversarial = hinge_g_loss(fake_outputs)
            g_loss = g_loss + config.adversarial_weight * adversarial
            losses["adv"] = adversarial.item()
            if config.feature_matching_weight > 0:
                with torch.no_grad(), autocast(device, precision):
                    real_outputs = self.discriminator(state, real)
                matching = feature_matching_loss(real_outputs, fake_outputs)
                g_loss = g_loss + config.feature_matching_weight * matching
                losses["fm"] = matching.item()
        if self.perceptual is not None:
            with autocast(device, precision):
                perceptual = self.perceptual(fake, real)
            g_loss = g_loss + config.perceptual_weight * perceptual
            losses["vgg"] = perceptual.item()
        return g_loss, losses

    def write_checkpoint(self, folder: Path, step: int, rng=None) -> None:
        """Writes ``trainer.safetensors``/``.json`` into ``folder``: the generator (with its
        config, so that the checkpoint alone says what it holds), the discriminators, both
        optimisers, the step and the random streams (torch's, and the batches' ``rng``)."""
        tensors, g_meta = optimizer_to_tensors(self.generator_optimizer, "g_opt")
        tensors |= module_to_tensors(self.generator, "generator")
        random_tensors, random_meta = random_state(next(self.generator.parameters()).device, rng)
        tensors |= random_tensors
        meta = {
            **random_meta,
            "step": step,
            "config": asdict(self.config),
            "generator": self.generator.config.to_dict(),
            "g_opt": g_meta,
            "precision": self.precision,
            "loss_weights": self.loss_weights,
        }
        if self.discriminator is not None:
            tensors |= module_to_tensors(self.discriminator, "d")
            d_tensors, meta["d_opt"] = optimizer_to_tensors(self.discriminator_optimizer, "d_opt")
            tensors |= d_tensors
        save_tensors(folder, TRAINER, tensors, meta)

    def load_checkpoint(self, checkpoint: Path, optimizers: bool, rng=None) -> int:
        """Loads the weights of the checkpoint folder ``checkpoint`` (and, with ``optimizers``,
        the optimisers' states and the random streams, the batches' into ``rng``); returns its
        step. A checkpoint without discriminators (an L1-only run) leaves this trainer's
        fresh."""
        tensors, saved = load_tensors(checkpoint, TRAINER)
        # The trainer file carries its own copy of the generator's weights, so that a crash
        # between two files' writes never pairs weights with another step's optimiser moments.
        self.generator.load_state_dict(module_state_from_tensors(tensors, "generator"))
        with_discriminators = self.discriminator is not None and "d_opt" in saved
        if with_discriminators:
            self.discriminator.load_state_dict(module_state_from_tensors(tensors, "d"))
        if optimizers:
            optimizer_from_tensors(self.generator_optimizer, "g_opt", tensors, saved["g_opt"])
            if with_discriminators:
                optimizer_from_tensors(
                    self.discriminator_optimizer, "d_opt", tensors, saved["d_opt"]
                )
            device = next(self.generator.parameters()).device
            restore_random_state(tensors, saved, device, rng)
        return saved["step"]


def build_trainer(
    config: GeneratorTrainConfig,
    model_config: GeneratorConfig,
    train_states: np.ndarray,
    device: torch.device,
    precision: str,
) -> GeneratorTrainer:
    """The fresh generator of ``model_config``, the discriminators (when ``adversarial_weight``
    is positive) and the VGG loss (when ``perceptual_weight`` is) on ``device``, standardising
    states by the statistics of ``train_states``."""
    mean, std = train_states.mean(axis=0), train_states.std(axis=0)
    generator = S2PGenerator(model_config)
    generator.set_state_statistics(mean, std)
    discriminator = None
    if config.adversarial_weight > 0:
        discriminator = MultiScaleDiscriminator(
            model_config.state_dim,
            base_channels=DISCRIMINATOR_CHANNELS,
            norm=config.discriminator_norm,
        )
        discriminator.set_state_statistics(mean, std)
        discriminator.to(device)
    perceptual = None
    if config.perceptual_weight > 0:
        perceptual = PerceptualLoss.from_local(config.vgg_weights).to(device)
    return GeneratorTrainer(config, generator.to(device), discriminator, perceptual, precision)


def run_checkpoint(run: str | Path) -> Path:
    """The newest checkpoint folder, ``checkpoints/step_<N>``, of the generator run folder
    ``run``.

    Raises:
        FileNotFoundError: ``run`` holds no generator run.
        ValueError: ``run`` is a run folder of another layout.
    """
    checkpoint = latest_checkpoint(run, CHECKPOINT_MARKER)
    if checkpoint is None:
        raise FileNotFoundError(
            f"{run} holds no generator run (no {CHECKPOINT_MARKER} in "
            f"{Path(run) / 'checkpoints'}). Pass the folder a `s2p-gym train generator --out` "
            "wrote."
        )
    return checkpoint


def run_start_step(run: Path) -> int:
    """Where a run's own steps start in its lineage: 0 for a fresh run; for one begun with
    ``--init-from``, the step its source run had reached (and so on up the chain), so the
    curves of a run and of its fine-tunes join up on one step axis."""
    run, seen, offset = Path(run), set(), 0
    while True:
        saved = json.loads((run_checkpoint(run) / CHECKPOINT_MARKER).read_text())
        source = saved["config"].get("init_from")
        if not source or run.resolve() in seen:
            return offset
        seen.add(run.resolve())
        run = Path(source)
        offset += json.loads((run_checkpoint(run) / CHECKPOINT_MARKER).read_text())["step"]


class Split(NamedTuple):
    """The episodes a run trains on and holds out, as frame indices."""

    train_pairs: np.ndarray
    """Frames of the training episodes with a predecessor (the state statistics' frames)."""
    train_ends: np.ndarray
    """Frames of the training episodes with ``unroll`` predecessors: the chains' ends."""
    holdout_starts: np.ndarray
    """First frames of the held-out episodes."""
    holdout_targets: np.ndarray
    """Frames of the held-out episodes with a predecessor (the sample grids')."""
    record: dict
    """What ``split.json`` records of it."""


def load_training_data(config: GeneratorTrainConfig) -> tuple[OfflineData, Split]:
    """The dataset of ``config`` at the generator's image side, and its split into whole
    training and held-out episodes."""
    with_physics = config.model.pose_maps or config.model.floor_maps
    data = load_offline_data(config.dataset, with_physics=with_physics)
    if data.frames is None:
        raise ValueError(f"{config.dataset} stores states only; the generator needs pixels.")
    data = data.resized(config.image_size or data.frames.shape[1])
    train_starts, holdout_starts = split_episodes(data, config.holdout_fraction, config.seed)
    train_pairs = pair_targets(data, train_starts)
    train_ends = pair_targets(data, train_starts, predecessors=config.unroll)
    holdout_targets = pair_targets(data, holdout_starts)
    if len(train_ends) == 0:
        raise ValueError(
            f"No training episode of {config.dataset} is longer than --unroll {config.unroll}."
        )
    record = {
        "dataset": config.dataset,
        "holdout_episode_starts": holdout_starts.tolist(),
        "train_pairs": len(train_pairs),
        "holdout_pairs": len(holdout_targets),
    }
    return data, Split(train_pairs, train_ends, holdout_starts, holdout_targets, record)


def _saved_generator_config(checkpoint: Path) -> GeneratorConfig:
    """The generator config of a checkpoint, in its trainer.json."""
    saved = json.loads((checkpoint / CHECKPOINT_MARKER).read_text())
    return GeneratorConfig.from_dict(saved["generator"])


def check_compatible(
    run: Path,
    checkpoint: Path,
    expected: GeneratorConfig,
    discriminator_norm: str | None,
    split: dict,
    action: str,
) -> None:
    """Refuses to ``action`` (resume, start from) the run folder ``run`` (its newest checkpoint
    ``checkpoint``) when its generator has another architecture than ``expected`` (loading its
    weights into another config would change the function silently, or fail half-way), when
    its discriminators were normalised otherwise than ``discriminator_norm`` (None: the new run
    has no discriminators to load; the weights would load without error, as instance norm has
    no parameters, into another function), or when its held-out episodes differ from
    ``split``'s (the generator would then have trained on episodes that evaluation reports as
    held out)."""
    # every field, those to_dict leaves out (no floor maps) included
    saved = asdict(_saved_generator_config(checkpoint))
    differ = {
        name: (value, getattr(expected, name))
        for name, value in saved.items()
        if getattr(expected, name) != value
    }
    trainer_config = json.loads((checkpoint / CHECKPOINT_MARKER).read_text())["config"]
    saved_norm = trainer_config["discriminator_norm"]
    if discriminator_norm is not None and saved_norm != discriminator_norm:
        differ["discriminator_norm"] = (saved_norm, discriminator_norm)
    if differ:
        details = ", ".join(f"{k}: saved {a!r}, asked {b!r}" for k, (a, b) in differ.items())
        raise ValueError(
            f"Cannot {action} {run}: its generator differs from these arguments ({details}). "
            "Pass the run's own model arguments, or train into a new --out."
        )
    saved_split = read_split(run) or {}
    keys = ("dataset", "holdout_episode_starts")
    if saved_split and any(saved_split.get(key) != split[key] for key in keys):
        raise ValueError(
            f"Cannot {action} {run}: these arguments hold out other episodes than the run "
            f"did ({run / 'split.json'}). Pass the run's own --dataset, --seed and "
            "--holdout-fraction, or train into a new --out."
        )


def trained_on_lineage(source: Path | None, data: OfflineData, dataset: str) -> list:
    """Every build of the dataset the weights train on (the run's only fingerprint of its data:
    the simulator versions that made the episodes): the ``source`` run's, warned about when
    they differ from this one's, and this one's."""
    trained_on = []
    if source is not None:
        trained_on = trained_on_builds(read_split(source) or {})
        warning = other_build_warning(str(source), dataset, trained_on, data.requirements)
        if warning:
            warnings.warn(warning, stacklevel=3)
    if list(data.requirements) not in trained_on:
        trained_on = [*trained_on, list(data.requirements)]
    return trained_on


def _sample_chains(
    config: GeneratorTrainConfig,
    trainer: GeneratorTrainer,
    data: OfflineData,
    ends,
    rng,
    device,
    cameras: np.ndarray | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The tensors of :func:`chain_batch` for ``batch_size`` random chains ending at ``ends``
    (with ``self_conditioning``, some start frames generated instead of real)."""
    chains = chain_indices(ends[rng.integers(0, len(ends), config.batch_size)], config.unroll)
    chains = distributed.shard(chains)  # this rank's rows of the global batch
    state, real, first, camera = chain_batch(data, chains, device, cameras)
    if config.self_conditioning > 0:  # unroll == 1: the chain end is the single target
        if cameras is not None:
            raise ValueError("self_conditioning does not support floor maps; pass --unroll.")
        share = config.self_conditioning
        first = _self_condition(trainer.generator, data, chains[:, 1], first, share, rng)
    return state, real, first, camera


def _checkpoint(run: Run, trainer: GeneratorTrainer, step: int, rng) -> None:
    """Publishes the checkpoint of ``step``, then the drop-in model at the top of the run."""
    run.save_checkpoint(step, lambda folder: trainer.write_checkpoint(folder, step, rng))
    trainer.generator.save(run.out)


def _log_checkpoint(
    run: Run,
    config: GeneratorTrainConfig,
    trainer,
    data,
    eval_starts,
    step: int,
    row: dict,
    cameras: np.ndarray | None = None,
) -> None:
    """Scores the held-out episodes, appends ``row`` and the scores to ``log.csv`` and redraws
    ``curve.png``."""
    horizon = config.holdout_eval_horizon
    scores = holdout_scores(trainer.generator, data, eval_starts, horizon, cameras)
    if scores:
        run.write(
            f"step {step}: held-out PSNR after {horizon} recurrent steps "
            f"{scores[f'holdout_psnr_h{horizon}']:.2f} dB (copy previous frame "
            f"{scores[f'copy_prev_psnr_h{horizon}']:.2f})"
        )
    run.log("log", row | scores)
    plot_holdout_curve(run.out / "log.csv", horizon, run.out / "curve.png")


def _weights_source(run: Run, config: GeneratorTrainConfig) -> tuple[Path, Path, str] | None:
    """The run folder and checkpoint the new weights start from, and what is done with them
    (``resume``, ``start from``); None for a fresh start."""
    if run.checkpoint is not None:
        return run.out, run.checkpoint, "resume"
    if config.init_from is not None:
        return Path(config.init_from), run_checkpoint(config.init_from), "start from"
    return None


def _fit_keypoints(
    run: Run, config: GeneratorTrainConfig, trainer: GeneratorTrainer, data, split: Split
) -> None:
    """Fits the body maps' keypoint network of a fresh ``pose_maps`` run into its generator and
    records its figures in ``keypoints.json``."""
    image_size = trainer.generator.config.image_size
    fit = fit_keypoints(
        data,
        config.dataset,
        split.train_pairs,
        split.holdout_targets,
        image_size,
        config.seed,
        run.device,
        steps=config.keypoint_steps,
    )
    trainer.generator.set_keypoints(fit.model)
    if run.is_main:
        write_json(run.out / "keypoints.json", fit.report)
    run.write(
        f"keypoints: held-out end points {fit.report['holdout_error_px_mean']:.2f} px off on "
        f"average (95th percentile {fit.report['holdout_error_px_p95']:.2f} px)"
    )


def _floor_cameras(
    run: Run, config: GeneratorTrainConfig, data: OfflineData, split: Split
) -> tuple[FloorCamera | None, np.ndarray | None]:
    """With ``floor_maps``: the :class:`FloorCamera` of the dataset's task, its tracking fitted
    on the training frames (figures in ``floor.json``), and every frame's exact camera
    ``(F, 2)`` from its stored physics state; else ``(None, None)``."""
    if not config.model.floor_maps:
        return None, None
    env = env_for_dataset(config.dataset)
    try:
        frames = split.train_pairs
        floor, report = fit_floor_camera(
            env, data.states[frames], data.physics[frames], data.scene[frames]
        )
        cameras = camera_positions(env, data.physics, data.scene).camera
    finally:
        env.close()
    if run.is_main:
        write_json(run.out / "floor.json", report)
    run.write(
        "floor: camera fit from the state off by "
        f"{report['offset_residual_px64_p95']:.2f} px (x) and "
        f"{report['height_residual_px64_p95']:.2f} px (z) at 64 px, 95th percentile"
    )
    return floor, cameras


def train(config: GeneratorTrainConfig) -> dict:
    """Trains the generator of ``config`` in the run folder ``config.run.out`` (or resumes it);
    returns the summary (also in ``summary.json``)."""
    run = Run(
        config.run.filled(dataset=dataset_name(config.dataset)), "generator", CHECKPOINT_MARKER
    )
    torch.manual_seed(config.seed)
    precision = run.precision
    data, split = load_training_data(config)
    body_geoms = body_geom_count(config.dataset) if config.model.pose_maps else 0
    floor, cameras = _floor_cameras(run, config, data, split)
    model_config = config.generator_config(
        data.states.shape[1], data.frames.shape[1], body_geoms, floor
    )
    source = _weights_source(run, config)
    if source is not None:
        norm = config.discriminator_norm if config.adversarial_weight > 0 else None
        check_compatible(*source[:2], model_config, norm, split.record, action=source[2])
    lineage = trained_on_lineage(source[0] if source else None, data, config.dataset)
    if run.is_main:
        write_json(run.out / "split.json", split.record | {"trained_on_requirements": lineage})
    train_states = data.states[split.train_pairs]
    trainer = build_trainer(config, model_config, train_states, run.device, precision)
    initial = 0
    rng = np.random.default_rng([config.seed, 0])  # the chains
    if run.checkpoint is not None:
        initial = trainer.load_checkpoint(run.checkpoint, optimizers=True, rng=rng)
    elif source is not None:
        trainer.load_checkpoint(source[1], optimizers=False)
    elif model_config.pose_maps:
        _fit_keypoints(run, config, trainer, data, split)
    run.distribute(trainer.optimizers, config.seed, initial)

    samples = split.holdout_targets[np.linspace(0, len(split.holdout_targets) - 1, 4).astype(int)]
    eval_starts = split.holdout_starts[: config.holdout_eval_episodes]
    distributed.shard_size(config.batch_size)  # a batch the ranks cannot split fails here
    frames_per_step = config.batch_size * config.unroll  # over all ranks
    started = time.perf_counter()
    losses: dict[str, float] = {}
    for step in run.steps(config.steps, initial=initial):
        trainer.set_learning_rate(config.learning_rate(step - 1))
        batch = _sample_chains(config, trainer, data, split.train_ends, rng, run.device, cameras)
        losses = trainer.step(*batch)
        images_per_s = (step - initial) * frames_per_step / (time.perf_counter() - started)
        if step % 10 == 0:
            run.postfix(img_s=f"{images_per_s:.0f}", **losses)
        if not run.is_main:  # rank 0 alone draws, scores and checkpoints
            continue
        if step % config.sample_every == 0 or run.final_step:
            path = run.out / "samples" / f"step_{step:07d}.png"
            _sample_grid(trainer.generator, data, samples, path, run.device, cameras)
        if step % config.checkpoint_every == 0 or run.final_step:
            _checkpoint(run, trainer, step, rng)
            row = {"step": step, "images_per_s": f"{images_per_s:.1f}"}
            row |= {"lr": config.learning_rate(step - 1)} | dict(sorted(losses.items()))
            _log_checkpoint(run, config, trainer, data, eval_starts, step, row, cameras)
    return run.finish(
        {
            "losses": losses,
            "images_per_s": run.steps_per_s * frames_per_step,
            "precision": precision,
            "loss_weights": trainer.loss_weights,
            "parameters": sum(p.numel() for p in trainer.generator.parameters()),
        }
    )
