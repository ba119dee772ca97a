"""The sequential latent variable model of the paper's offline-RL protocol (appendix B).

The paper follows SLAC (Lee et al. 2020): a convolutional image encoder ``h_t = E(I_t)``, a
two-part latent ``z_t = (z1_t, z2_t)`` with a posterior ``q(z_t | h_t, z_{t-1}, a_{t-1})`` and a
prior ``p(z_t | z_{t-1}, a_{t-1})``, and an image decoder ``p(I_t | z_t)``, trained on sequences
of ``tau = 8`` frames by the evidence lower bound::

    ELBO = E_q [ sum_t log p(I_t | z_t)
                 - KL(q(z1_t | h_t, z2_{t-1}, a_{t-1}) || p(z1_t | z2_{t-1}, a_{t-1})) ]

As in SLAC, only ``z1`` (32-d) is inferred from the image; ``z2`` (256-d) is drawn from the
same conditional under posterior and prior, ``p(z2_t | z1_t, z2_{t-1}, a_{t-1})``, so its KL
term is zero; at ``t = 0``: ``p(z1_0) = N(0, I)``, ``q(z1_0 | h_0)`` and ``p(z2_0 | z1_0)``. The
latent has ``32 + 256 = 288`` dimensions, the paper's.

**Adapted to 64 px.** The paper's encoder has 6 convs with kernels 5, 3, 3, 3, 3, 4, all
stride 2, for 128 px frames: a 5x5 stride-2 conv, 3x3 stride-2 convs down to 4x4, then a 4x4
conv to a 1x1 feature (SLAC's last conv is unpadded). At 64 px the same plan has one 3x3 conv
fewer (5 convs: 64 -> 32 -> 16 -> 8 -> 4 -> 1); the decoder mirrors it with transposed
convs. :func:`conv_plan` gives the plan for any power-of-two size from 16 px.

Images are in ``[-1, 1]``; the decoder's Gaussian has a fixed standard deviation
(:attr:`LatentModelConfig.decoder_std`), so ``-log p(I | z)`` is a scaled squared error.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from s2p_gym.checkpoint import config_from_dict, load_tensors, save_tensors

__all__ = [
    "LATENT_FORMAT",
    "LATENT_NAME",
    "LatentArchitecture",
    "LatentModel",
    "LatentModelConfig",
    "conv_plan",
]

LATENT_FORMAT = "s2p-latent-v1"
LATENT_NAME = "latent"
"""The model's files in a run folder: ``latent.safetensors`` and ``latent.json``."""
_LEAKY_SLOPE = 0.2
_MIN_STD = 1e-5


def conv_plan(image_size: int) -> list[tuple[int, int, int]]:
    """``(kernel, stride, padding)`` of each encoder conv for ``image_size`` px frames: a 5x5
    stride-2 conv, 3x3 stride-2 convs down to 4x4, then an unpadded 4x4 conv to 1x1.

    Raises:
        ValueError: ``image_size`` is not a power of two of at least 16.
    """
    if image_size < 16 or image_size & (image_size - 1):
        raise ValueError(f"image_size must be a power of two >= 16, got {image_size}.")
    middle = int(math.log2(image_size)) - 3  # 3x3 stride-2 convs from size / 2 down to 4
    return [(5, 2, 2)] + [(3, 2, 1)] * middle + [(4, 1, 0)]


@dataclass(kw_only=True)
class LatentArchitecture:
    """The latent model's widths, whatever data it models (the defaults are SLAC's and the
    paper's); :class:`LatentModelConfig` adds the data's action size and image side."""

    feature_dim: int = 256
    """Size of the encoder's output ``h_t`` (SLAC: 256)."""
    z1_dim: int = 32
    """The stochastic part inferred from the image (SLAC: 32)."""
    z2_dim: int = 256
    """The part carried by the prior (SLAC: 256; with z1 the paper's 288)."""
    hidden: int = 256
    """Width of the two hidden layers of every Gaussian MLP (SLAC: 256)."""
    decoder_std: float = math.sqrt(0.1)
    """Fixed standard deviation of the decoder's Gaussian, in ``[-1, 1]`` image units (SLAC:
    sqrt(0.1))."""

    def __post_init__(self) -> None:
        for name in ("feature_dim", "z1_dim", "z2_dim", "hidden"):
            _check_positive_int(self, name)
        if not (math.isfinite(self.decoder_std) and self.decoder_std > 0):
            raise ValueError(f"decoder_std must be > 0, got {self.decoder_std}.")


def _check_positive_int(config: Any, name: str) -> None:
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{type(config).__name__}.{name} must be an int >= 1, got {value!r}.")


@dataclass(kw_only=True)
class LatentModelConfig(LatentArchitecture):
    """Everything that builds a :class:`LatentModel`: its architecture and the data's sizes."""

    action_dim: int
    """Size of the actions (from the dataset)."""
    image_size: int = 64
    """Side of the frames (the paper: 128; :func:`conv_plan`)."""

    def __post_init__(self) -> None:
        _check_positive_int(self, "action_dim")
        conv_plan(self.image_size)
        super().__post_init__()

    @classmethod
    def build(
        cls, architecture: LatentArchitecture, action_dim: int, image_size: int
    ) -> LatentModelConfig:
        """The config of ``architecture`` for actions of ``action_dim`` and ``image_size`` px."""
        fields = {f.name: getattr(architecture, f.name) for f in dataclasses.fields(architecture)}
        return cls(action_dim=action_dim, image_size=image_size, **fields)

    @property
    def latent_dim(self) -> int:
        """Size of ``z = (z1, z2)``: the features the offline learners see."""
        return self.z1_dim + self.z2_dim

    @property
    def channels(self) -> list[int]:
        """Output channels of each encoder conv: 32, 64, 128, 256, then 256 up to the last,
        which outputs ``feature_dim``."""
        count = len(conv_plan(self.image_size))
        widths = [min(32 * 2**index, 256) for index in range(count - 1)]
        return [*widths, self.feature_dim]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LatentModelConfig:
        return config_from_dict(cls, data, f"{LATENT_FORMAT} config")


class Gaussian(nn.Module):
    """A diagonal Gaussian whose mean and std are an MLP of its inputs (two hidden layers,
    leaky ReLU; the std through softplus, as SLAC)."""

    def __init__(self, in_dim: int, out_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden),
            nn.LeakyReLU(_LEAKY_SLOPE),
            nn.Linear(hidden, hidden),
            nn.LeakyReLU(_LEAKY_SLOPE),
            nn.Linear(hidden, 2 * out_dim),
        )

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # float32 out whatever the autocast: the KL and the sampling need the precision.
        mean, raw = self.net(torch.cat(inputs, dim=-1)).float().chunk(2, dim=-1)
        return mean, F.softplus(raw) + _MIN_STD


def gaussian_kl(
    mean_q: torch.Tensor, std_q: torch.Tensor, mean_p: torch.Tensor, std_p: torch.Tensor
) -> torch.Tensor:
    """``KL(N(mean_q, std_q) || N(mean_p, std_p))`` summed over the last axis."""
    ratio = (std_q / std_p) ** 2
    difference = ((mean_q - mean_p) / std_p) ** 2
    return 0.5 * (ratio + difference - 1.0 - torch.log(ratio)).sum(dim=-1)


class LatentModel(nn.Module):
    """SLAC's sequential latent model on frames of :class:`LatentModelConfig`'s size; see the
    module docstring. :meth:`elbo` trains it, :meth:`filter` gives the features of a sequence
    (the posterior means, as a policy in its latent space sees them)."""

    def __init__(self, config: LatentModelConfig) -> None:
        super().__init__()
        if not isinstance(config, LatentModelConfig):
            raise ValueError(f"Expected a LatentModelConfig, got {type(config).__name__}.")
        self.config = config
        plan, channels = conv_plan(config.image_size), config.channels
        layers: list[nn.Module] = []
        inputs = [3, *channels[:-1]]
        for (kernel, stride, padding), before, width in zip(plan, inputs, channels, strict=True):
            layers.append(nn.Conv2d(before, width, kernel, stride, padding))
            layers.append(nn.LeakyReLU(_LEAKY_SLOPE))
        self.encoder = nn.Sequential(*layers)
        # The decoder mirrors the encoder: transposed convs from the 1x1 latent map up.
        decoder: list[nn.Module] = []
        widths = [config.latent_dim, *channels[::-1][1:], 3]
        for index, (kernel, stride, padding) in enumerate(plan[::-1]):
            extra = stride - 1 if stride > 1 else 0  # output_padding: exact doubling
            decoder.append(
                nn.ConvTranspose2d(widths[index], widths[index + 1], kernel, stride, padding, extra)
            )
            if index < len(plan) - 1:
                decoder.append(nn.LeakyReLU(_LEAKY_SLOPE))
        self.decoder = nn.Sequential(*decoder)
        z1, z2, a, h, hidden = (
            config.z1_dim,
            config.z2_dim,
            config.action_dim,
            config.feature_dim,
            config.hidden,
        )
        self.z2_init = Gaussian(z1, z2, hidden)  # p(z2_0 | z1_0), prior and posterior
        self.z1_prior = Gaussian(z2 + a, z1, hidden)  # p(z1_t | z2_{t-1}, a_{t-1})
        self.z2_transition = Gaussian(z1 + z2 + a, z2, hidden)  # p(z2_t | z1_t, z2_{t-1}, a)
        self.z1_init_posterior = Gaussian(h, z1, hidden)  # q(z1_0 | h_0)
        self.z1_posterior = Gaussian(h + z2 + a, z1, hidden)  # q(z1_t | h_t, z2_{t-1}, a)

    # -- pieces -----------------------------------------------------------------------------
    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """``(..., 3, S, S)`` images in ``[-1, 1]`` -> features ``(..., feature_dim)``."""
        batch_shape = images.shape[:-3]
        flat = images.reshape(-1, *images.shape[-3:])
        return self.encoder(flat).reshape(*batch_shape, -1)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        """Latents ``(..., latent_dim)`` -> the decoder's mean images ``(..., 3, S, S)``."""
        batch_shape = latent.shape[:-1]
        flat = latent.reshape(-1, latent.shape[-1], 1, 1)
        images = self.decoder(flat)
        return images.reshape(*batch_shape, *images.shape[-3:])

    def _posterior(
        self, features: torch.Tensor, actions: torch.Tensor, sample: bool
    ) -> dict[str, torch.Tensor]:
        """Runs the posterior over ``features (B, T, h)`` and ``actions (B, T - 1, a)``
        (``actions[:, t]`` leads from frame ``t`` to ``t + 1``); returns the latents
        ``(B, T, latent_dim)`` and the per-step KL ``(B, T)`` to the prior."""
        steps = features.shape[1]
        latents, kls = [], []
        mean, std = self.z1_init_posterior(features[:, 0])
        z1 = mean + std * torch.randn_like(std) if sample else mean
        kls.append(gaussian_kl(mean, std, torch.zeros_like(mean), torch.ones_like(std)))
        z2_mean, z2_std = self.z2_init(z1)
        z2 = z2_mean + z2_std * torch.randn_like(z2_std) if sample else z2_mean
        latents.append(torch.cat([z1, z2], dim=-1))
        for t in range(1, steps):
            action = actions[:, t - 1]
            mean, std = self.z1_posterior(features[:, t], z2, action)
            prior_mean, prior_std = self.z1_prior(z2, action)
            kls.append(gaussian_kl(mean, std, prior_mean, prior_std))
            z1 = mean + std * torch.randn_like(std) if sample else mean
            z2_mean, z2_std = self.z2_transition(z1, z2, action)
            z2 = z2_mean + z2_std * torch.randn_like(z2_std) if sample else z2_mean
            latents.append(torch.cat([z1, z2], dim=-1))
        return {"latent": torch.stack(latents, dim=1), "kl": torch.stack(kls, dim=1)}

    # -- training and features --------------------------------------------------------------
    def elbo(self, images: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        """Sequences ``images (B, T, 3, S, S)`` in ``[-1, 1]`` and ``actions (B, T - 1, a)`` ->
        ``loss`` (the negative ELBO per sequence, averaged over the batch), its two terms
        ``reconstruction`` (``-log p(I | z)`` summed over pixels and steps) and ``kl``, and the
        reconstructed mean images."""
        self._check(images, actions)
        posterior = self._posterior(self.encode(images), actions, sample=True)
        reconstruction = self.decode(posterior["latent"]).float()  # float32 under autocast
        std = self.config.decoder_std
        log_likelihood = -0.5 * ((images - reconstruction) / std) ** 2 - math.log(
            std * math.sqrt(2 * math.pi)
        )
        negative_log_likelihood = -log_likelihood.flatten(2).sum(-1).sum(-1)  # (B,)
        kl = posterior["kl"].sum(-1)
        return {
            "loss": (negative_log_likelihood + kl).mean(),
            "reconstruction": negative_log_likelihood.mean(),
            "kl": kl.mean(),
            "images": reconstruction,
        }

    def filter(self, images: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The features of each frame of a sequence given the frames and actions so far: the
        posterior means ``(B, T, latent_dim)`` (deterministic, so a frame's feature is the same
        whenever it is computed)."""
        self._check(images, actions)
        return self._posterior(self.encode(images), actions, sample=False)["latent"]

    def filter_step(
        self, image: torch.Tensor, previous: torch.Tensor | None, action: torch.Tensor | None
    ) -> torch.Tensor:
        """One step of :meth:`filter`: ``image (B, 3, S, S)``, the previous latent ``(B, 288)``
        and the action taken since (both None at an episode's first frame) -> the latent."""
        features = self.encode(image)
        if previous is None:
            z1, _ = self.z1_init_posterior(features)
            z2, _ = self.z2_init(z1)
        else:
            z2_before = previous[:, self.config.z1_dim :]
            z1, _ = self.z1_posterior(features, z2_before, action)
            z2, _ = self.z2_transition(z1, z2_before, action)
        return torch.cat([z1, z2], dim=-1)

    def _check(self, images: torch.Tensor, actions: torch.Tensor) -> None:
        size, action_dim = self.config.image_size, self.config.action_dim
        if images.ndim != 5 or tuple(images.shape[2:]) != (3, size, size):
            raise ValueError(
                f"Expected image sequences of shape (B, T, 3, {size}, {size}), got "
                f"{tuple(images.shape)}."
            )
        expected = (images.shape[0], images.shape[1] - 1, action_dim)
        if tuple(actions.shape) != expected:
            raise ValueError(
                f"Expected actions of shape {expected} (one between each pair of frames), got "
                f"{tuple(actions.shape)}."
            )

    # -- checkpoints ------------------------------------------------------------------------
    def save(self, directory: str | os.PathLike) -> Path:
        """Writes ``latent.safetensors`` and ``latent.json`` into ``directory``."""
        meta = {"format": LATENT_FORMAT, "config": self.config.to_dict()}
        return save_tensors(directory, LATENT_NAME, self.state_dict(), meta)

    @classmethod
    def load(cls, directory: str | os.PathLike, device: str | torch.device = "cpu") -> LatentModel:
        """Rebuilds a model saved by :meth:`save`, on ``device``, in eval mode."""
        tensors, meta = load_tensors(directory, LATENT_NAME)
        if meta.get("format") != LATENT_FORMAT:
            raise ValueError(
                f"{Path(directory) / (LATENT_NAME + '.json')} has format "
                f"{meta.get('format')!r}, expected {LATENT_FORMAT!r}."
            )
        model = cls(LatentModelConfig.from_dict(meta["config"]))
        model.load_state_dict(tensors, strict=True)
        return model.to(device).eval()
