"""Training objectives (paper section 3.1): hinge GAN loss, pix2pixHD feature matching and VGG19
perceptual loss.

``L_D = E[relu(1 - D(s, I))] + E[relu(1 + D(s, G(.)))]``, ``L_G = -E[D(s, G(.))]``; pix2pixHD's
VGG loss ``sum_i w_i |phi_i(x) - phi_i(y)|_1`` over relu1_1..relu5_1 with
``w = (1/32, 1/16, 1/8, 1/4, 1)``. ImageNet weights cannot be downloaded here, so the perceptual
loss is built only from a local file; without one training falls back to discriminator feature
matching, which needs no pretrained weights.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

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

logger = logging.getLogger(__name__)

TORCHVISION_VGG19_FILE = "vgg19-dcbbe8e4.pth"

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


# torchvision's VGG19 ("E") configuration up to conv5_1: 'M' is a 2x2 max pool.
_VGG19_CFG: tuple[int | str, ...] = (
    64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M", 512,
)  # fmt: skip
# Indices, in torchvision's vgg19().features, of relu1_1, relu2_1, relu3_1, relu4_1, relu5_1.
_VGG19_TAPS = (1, 6, 11, 20, 29)


class VGG19Features(nn.Module):
    """VGG19's conv stack up to relu5_1, laid out as torchvision's ``vgg19().features``.

    Module ``features.<i>`` matches torchvision's index ``i`` (0..29), so the ``features.*``
    entries of a torchvision VGG19 state dict load directly; ``forward`` returns
    ``[relu1_1, relu2_1, relu3_1, relu4_1, relu5_1]``.
    """

    layer_names = ("relu1_1", "relu2_1", "relu3_1", "relu4_1", "relu5_1")

    def __init__(self) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        in_channels = 3
        for item in _VGG19_CFG:
            if item == "M":
                layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
            else:
                layers += [nn.Conv2d(in_channels, int(item), 3, padding=1), nn.ReLU(inplace=True)]
                in_channels = int(item)
        self.features = nn.Sequential(*layers)
        assert len(self.features) == _VGG19_TAPS[-1] + 1

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """ImageNet-normalised ``(B, 3, H, W)`` -> the five relu feature maps."""
        outputs = []
        for index, layer in enumerate(self.features):
            x = layer(x)
            if index in _VGG19_TAPS:
                outputs.append(x)
        return outputs


def _torch_home() -> Path:
    # torch.hub's rule: $TORCH_HOME, else $XDG_CACHE_HOME/torch, else ~/.cache/torch.
    if os.environ.get("TORCH_HOME"):
        return Path(os.environ["TORCH_HOME"]).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join("~", ".cache")
    return Path(cache).expanduser() / "torch"


def find_vgg19_weights(path: str | os.PathLike | None = None) -> Path | None:
    """Locates VGG19 weights without downloading anything.

    An explicit ``path`` must exist (else ``FileNotFoundError``); otherwise torchvision's cache
    file ``$TORCH_HOME/hub/checkpoints/vgg19-dcbbe8e4.pth`` is used when present; else ``None``.
    """
    if path is not None:
        candidate = Path(path).expanduser()
        if not candidate.is_file():
            raise FileNotFoundError(f"VGG19 weights file {candidate} does not exist.")
        return candidate
    cached = _torch_home() / "hub" / "checkpoints" / TORCHVISION_VGG19_FILE
    return cached if cached.is_file() else None


def load_vgg19_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Reads the ``features.*`` tensors of a VGG19 ``.safetensors`` or ``.pth`` state dict.

    ``.pth`` files are read with ``torch.load(weights_only=True)`` only (no arbitrary pickle);
    keys beyond relu5_1 (conv5_2.., classifier) are dropped.
    """
    path = Path(path)
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path))
    elif path.suffix in (".pth", ".pt"):
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    else:
        raise ValueError(
            f"Unsupported VGG19 weights format {path.suffix!r}: use .safetensors or .pth."
        )
    if not isinstance(state, dict):
        raise ValueError(f"{path} does not hold a state dict.")
    wanted = set(VGG19Features().state_dict())
    selected = {key: value for key, value in state.items() if key in wanted}
    missing = sorted(wanted - set(selected))
    if missing:
        raise ValueError(
            f"{path} lacks VGG19 entries {missing[:4]}{'...' if len(missing) > 4 else ''}."
        )
    return selected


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
    def from_local(cls, path: str | os.PathLike | None = None) -> PerceptualLoss | None:
        """Builds the loss from local weights (see :func:`find_vgg19_weights`), or returns
        ``None`` with a warning when there are none; nothing is ever downloaded."""
        found = find_vgg19_weights(path)
        if found is None:
            logger.warning(
                "No VGG19 weights found (looked for %s); the perceptual loss falls back to "
                "discriminator feature matching. Nothing is downloaded: place torchvision's %s "
                "there or pass a path to use it.",
                _torch_home() / "hub" / "checkpoints" / TORCHVISION_VGG19_FILE,
                TORCHVISION_VGG19_FILE,
            )
            return None
        vgg = VGG19Features()
        vgg.load_state_dict(load_vgg19_state_dict(found), strict=True)
        return cls(vgg)
