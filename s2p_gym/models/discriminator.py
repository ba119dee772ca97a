"""State-conditioned multi-scale PatchGAN discriminators (pix2pixHD, paper section 3.1).

pix2pixHD's ``NLayerDiscriminator`` with intermediate features kept (for the feature-matching
loss), spectral norm on the convs (optionally followed by instance norm on the inner ones, SPADE's
``spectralinstance``), and the state as extra input channels: a linear layer maps the state to a
few channels that are expanded over space and concatenated with the image.
"""

from __future__ import annotations

import math
from typing import Literal, get_args

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.parametrizations import spectral_norm

from s2p_gym.models.encoding import StateNormalizer

__all__ = [
    "DISCRIMINATOR_NORMS",
    "DiscriminatorNorm",
    "MultiScaleDiscriminator",
    "PatchDiscriminator",
]

# Normalisation after the spectrally normalised inner convs (never the first conv, which sees
# the image and state channels, nor the logit conv: pix2pixHD and SPADE leave both bare).
# ``none``: spectral norm alone, which keeps the logits small; ``instance``: each feature map
# standardised per sample, ``(x - mean_hw) / std_hw``, without affine parameters.
DiscriminatorNorm = Literal["none", "instance"]
DISCRIMINATOR_NORMS: tuple[str, ...] = get_args(DiscriminatorNorm)


class PatchDiscriminator(nn.Module):
    """pix2pixHD NLayer PatchGAN conditioned on the state.

    Layers (4x4 kernels, padding 2 as pix2pixHD): ``num_layers`` stride-2 convs starting at
    ``base_channels`` and doubling (capped at 512), one stride-1 conv doubling again, then a
    stride-1 conv to one logit channel; LeakyReLU 0.2 after every conv but the last.

    ``forward(state, image)`` expects the state as the caller wants it seen (already normalised;
    :class:`MultiScaleDiscriminator` normalises) and the image in ``[-1, 1]``; it returns the
    ``num_layers + 2`` intermediate feature maps, the last being the patch logits. ``norm`` is
    one of :data:`DISCRIMINATOR_NORMS`.
    """

    def __init__(
        self,
        state_dim: int,
        image_channels: int = 3,
        base_channels: int = 64,
        num_layers: int = 3,
        state_channels: int = 8,
        norm: DiscriminatorNorm = "none",
    ) -> None:
        super().__init__()
        if state_dim < 1 or num_layers < 1 or base_channels < 1 or state_channels < 1:
            raise ValueError(
                "PatchDiscriminator needs state_dim, base_channels, num_layers, state_channels "
                f">= 1; got {state_dim}, {base_channels}, {num_layers}, {state_channels}."
            )
        if norm not in DISCRIMINATOR_NORMS:
            raise ValueError(f"norm must be one of {DISCRIMINATOR_NORMS}, got {norm!r}.")
        self.state_dim, self.image_channels = int(state_dim), int(image_channels)
        self.state_embedding = nn.Linear(state_dim, state_channels)
        kernel, padding = 4, math.ceil((4 - 1) / 2)
        channels = [image_channels + state_channels, base_channels]
        strides = [2]
        for _ in range(1, num_layers):
            channels.append(min(channels[-1] * 2, 512))
            strides.append(2)
        channels.append(min(channels[-1] * 2, 512))
        strides.append(1)
        stages = []
        for i, stride in enumerate(strides):
            conv = nn.Conv2d(channels[i], channels[i + 1], kernel, stride, padding)
            layers = [spectral_norm(conv)]
            if norm == "instance" and i > 0:
                layers.append(nn.InstanceNorm2d(channels[i + 1]))
            stages.append(nn.Sequential(*layers, nn.LeakyReLU(0.2)))
        stages.append(nn.Sequential(spectral_norm(nn.Conv2d(channels[-1], 1, kernel, 1, padding))))
        self.stages = nn.ModuleList(stages)

    def forward(self, state: torch.Tensor, image: torch.Tensor) -> list[torch.Tensor]:
        """``state (B, state_dim)``, ``image (B, C, H, W)`` -> list of feature maps."""
        if state.ndim != 2 or state.shape[1] != self.state_dim:
            raise ValueError(
                f"Expected states of shape (B, {self.state_dim}), got {tuple(state.shape)}."
            )
        if image.ndim != 4 or image.shape[:2] != (state.shape[0], self.image_channels):
            raise ValueError(
                f"Expected images of shape ({state.shape[0]}, {self.image_channels}, H, W), got "
                f"{tuple(image.shape)}."
            )
        batch, _, height, width = image.shape
        embedded = self.state_embedding(state.to(image.dtype))[:, :, None, None]
        x = torch.cat((image, embedded.expand(batch, -1, height, width)), dim=1)
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features


class MultiScaleDiscriminator(nn.Module):
    """``num_scales`` :class:`PatchDiscriminator` s; scale ``i`` sees the image downsampled ``i``
    times by ``avg_pool2d(3, stride 2, padding 1, count_include_pad=False)`` (pix2pixHD).

    Holds a :class:`StateNormalizer` (identity until :meth:`set_state_statistics`), so
    ``forward`` takes raw states like the generator does.
    """

    def __init__(
        self,
        state_dim: int,
        image_channels: int = 3,
        num_scales: int = 2,
        base_channels: int = 64,
        num_layers: int = 3,
        norm: DiscriminatorNorm = "none",
    ) -> None:
        super().__init__()
        if num_scales < 1:
            raise ValueError(f"num_scales must be >= 1, got {num_scales}.")
        self.num_scales = int(num_scales)
        self.normalizer = StateNormalizer(state_dim)
        self.discriminators = nn.ModuleList(
            PatchDiscriminator(state_dim, image_channels, base_channels, num_layers, norm=norm)
            for _ in range(num_scales)
        )

    def set_state_statistics(self, mean: np.ndarray, std: np.ndarray) -> None:
        """Sets the state mean and std used to standardise raw states."""
        self.normalizer.set_statistics(mean, std)

    def forward(self, state: torch.Tensor, image: torch.Tensor) -> list[list[torch.Tensor]]:
        """Raw ``state (B, state_dim)``, ``image (B, C, H, W)`` in ``[-1, 1]`` -> per scale
        (full resolution first) the list of feature maps, logits last."""
        state = self.normalizer(state)
        outputs = []
        for i, discriminator in enumerate(self.discriminators):
            if i > 0:
                image = F.avg_pool2d(image, 3, stride=2, padding=1, count_include_pad=False)
            outputs.append(discriminator(state, image))
        return outputs
