"""Training objectives (paper section 3.1): hinge GAN loss, pix2pixHD feature matching and VGG19
perceptual loss.

``L_D = E[relu(1 - D(s, I))] + E[relu(1 + D(s, G(.)))]``, ``L_G = -E[D(s, G(.))]``; pix2pixHD's
VGG loss ``sum_i w_i |phi_i(x) - phi_i(y)|_1`` over relu1_1..relu5_1 with
``w = (1/32, 1/16, 1/8, 1/4, 1)``. ImageNet weights are never downloaded, so the perceptual
loss is built only from a local file; discriminator feature matching needs no pretrained
weights.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from s2p_gym.models.backbones import (
    VGG19,
    TorchvisionFeatures,
    cached_weights_path,
    find_backbone_weights,
    load_backbone_state_dict,
)

__all__ = [
    "hinge_d_loss",
    "hinge_g_loss",
    "feature_matching_loss",
    "VGG19Features",
    "find_vgg19_weights",
    "load_vgg19_state_dict",
    "PerceptualLoss",
    "TORCHVISION_VGG19_FILE",
]


TORCHVISION_VGG19_FILE = VGG19.torchvision_file

Outputs = Sequence[Sequence[torch.Tensor]]
# The losses below reduce in float32: under bfloat16 autocast the discriminator's outputs carry
# 8 bits of mantissa, and a bf16 mean over a batch would round the loss and its gradient.


def _check_outputs(outputs: Outputs, name: str) -> None:
    if len(outputs) == 0 or any(len(scale) == 0 for scale in outputs):
        raise ValueError(f"{name} must be a non-empty list (per scale) of non-empty lists.")


def hinge_d_loss(real_outputs: Outputs, fake_outputs: Outputs) -> torch.Tensor:
    """Mean over scales of ``E[relu(1 - D(real))] + E[relu(1 + D(fake))]`` (last feature)."""
    _check_outputs(real_outputs, "real_outputs")
    _check_outputs(fake_outputs, "fake_outputs")
    if len(real_outputs) != len(fake_outputs):
        raise ValueError(f"{len(real_outputs)} real scales but {len(fake_outputs)} fake scales.")
    losses = [
        F.relu(1.0 - real[-1].float()).mean() + F.relu(1.0 + fake[-1].float()).mean()
        for real, fake in zip(real_outputs, fake_outputs, strict=True)
    ]
    return torch.stack(losses).mean()


def hinge_g_loss(fake_outputs: Outputs) -> torch.Tensor:
    """Mean over scales of ``-E[D(fake)]`` (last feature)."""
    _check_outputs(fake_outputs, "fake_outputs")
    return torch.stack([-fake[-1].float().mean() for fake in fake_outputs]).mean()


def feature_matching_loss(real_outputs: Outputs, fake_outputs: Outputs) -> torch.Tensor:
    """pix2pixHD feature matching: L1 between the discriminator's intermediate features (all but
    the logits) of real and fake images, real detached, averaged over scales and layers."""
    _check_outputs(real_outputs, "real_outputs")
    _check_outputs(fake_outputs, "fake_outputs")
    terms = []
    for real, fake in zip(real_outputs, fake_outputs, strict=True):
        if len(real) != len(fake):
            raise ValueError(f"{len(real)} real features but {len(fake)} fake features.")
        terms.extend(
            F.l1_loss(f.float(), r.detach().float())
            for r, f in zip(real[:-1], fake[:-1], strict=True)
        )
    if not terms:
        raise ValueError("Feature matching needs discriminators with intermediate features.")
    return torch.stack(terms).mean()


class VGG19Features(TorchvisionFeatures):
    """VGG19's conv stack up to relu5_1, laid out as torchvision's ``vgg19().features``
    (:data:`~s2p_gym.models.backbones.VGG19`): the ``features.*`` entries of a torchvision VGG19
    state dict load directly; ``forward`` returns ``[relu1_1, relu2_1, relu3_1, relu4_1,
    relu5_1]``.
    """

    layer_names = VGG19.tap_names

    def __init__(self) -> None:
        super().__init__(VGG19)


def find_vgg19_weights(path: str | os.PathLike | None = None) -> Path | None:
    """Locates VGG19 weights without downloading anything.

    An explicit ``path`` must exist (else ``FileNotFoundError``); otherwise torchvision's cache
    file ``$TORCH_HOME/hub/checkpoints/vgg19-dcbbe8e4.pth`` is used when present; else ``None``.
    """
    return find_backbone_weights(VGG19, path)


def load_vgg19_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Reads the ``features.*`` tensors of a VGG19 ``.safetensors`` or ``.pth`` state dict.

    ``.pth`` files are read with ``torch.load(weights_only=True)`` only (no arbitrary pickle);
    keys beyond relu5_1 (conv5_2.., classifier) are dropped.
    """
    return load_backbone_state_dict(VGG19, path)


class PerceptualLoss(nn.Module):
    """pix2pixHD's VGG loss: ``sum_i w_i L1(phi_i(x), phi_i(y).detach())`` with
    ``w = (1/32, 1/16, 1/8, 1/4, 1)`` over relu1_1..relu5_1 of a frozen VGG19.

    Inputs are images in ``[-1, 1]``, mapped to ``[0, 1]`` and normalised with ImageNet's mean
    and std before VGG.
    """

    weights = (1.0 / 32, 1.0 / 16, 1.0 / 8, 1.0 / 4, 1.0)

    def __init__(self, vgg: VGG19Features) -> None:
        super().__init__()
        self.vgg = vgg.eval()
        for parameter in self.vgg.parameters():
            parameter.requires_grad_(False)
        self.register_buffer(
            "mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False
        )
        self.register_buffer(
            "std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False
        )

    def train(self, mode: bool = True) -> PerceptualLoss:
        """Keeps the frozen VGG in eval mode whatever the surrounding module does."""
        super().train(mode)
        self.vgg.eval()
        return self

    def _features(self, images: torch.Tensor) -> list[torch.Tensor]:
        return self.vgg(((images + 1.0) * 0.5 - self.mean) / self.std)

    def forward(self, fake: torch.Tensor, real: torch.Tensor) -> torch.Tensor:
        """Weighted L1 between the VGG features of ``fake`` and (detached) ``real``."""
        if fake.shape != real.shape:
            raise ValueError(f"Shapes differ: fake {tuple(fake.shape)}, real {tuple(real.shape)}.")
        fake_features = self._features(fake)
        with torch.no_grad():
            real_features = self._features(real)
        return sum(
            weight * F.l1_loss(f.float(), r.float())
            for weight, f, r in zip(self.weights, fake_features, real_features, strict=True)
        )

    @classmethod
    def from_local(cls, path: str | os.PathLike | None = None) -> PerceptualLoss:
        """Builds the loss from local weights (see :func:`find_vgg19_weights`); nothing is
        ever downloaded.

        Raises:
            FileNotFoundError: no VGG19 weights at ``path``, or, unset, in torchvision's cache.
        """
        found = find_vgg19_weights(path)
        if found is None:
            raise FileNotFoundError(
                f"The VGG19 perceptual loss needs VGG19 ImageNet weights, and none are at "
                f"{cached_weights_path(VGG19)}. Nothing is downloaded: place torchvision's "
                f"{TORCHVISION_VGG19_FILE} there or pass --vgg-weights PATH, or train without "
                "the term (--perceptual-weight 0)."
            )
        vgg = VGG19Features()
        vgg.load_state_dict(load_vgg19_state_dict(found), strict=True)
        return cls(vgg)
