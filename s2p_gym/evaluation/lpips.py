"""LPIPS v0.1 (Zhang et al. 2018, "The Unreasonable Effectiveness of Deep Features as a
Perceptual Metric"), the perceptual distance of the paper's Table 7, from local weights only.

``d(x, y) = sum_l mean_{h,w} sum_c w_{l,c} (f_l(x) - f_l(y))_{c,h,w}^2`` where ``f_l`` is the
l-th tapped ReLU map of an ImageNet backbone (AlexNet or VGG16), divided at every pixel by its
norm over channels, ``w_l >= 0`` the learned per-channel weights (LPIPS's "lin" layers), and the
images, in ``[-1, 1]``, are shifted and scaled per channel before the backbone (v0.1's input
scaling, roughly ImageNet's normalisation). 0 for identical images, larger is less alike.

Two files are needed and neither is bundled nor downloaded:

- the backbone's ImageNet weights as torchvision saves them (by default torchvision's cache
  file, ``$TORCH_HOME/hub/checkpoints/alexnet-owt-7be5be79.pth`` or ``vgg16-397923af.pth``);
- the linear weights, ``weights/v0.1/<net>.pth`` of the ``lpips`` pip package (by default those
  of an installed ``lpips``, found without importing it; ``pip install lpips`` brings them).
"""

from __future__ import annotations

import importlib.util
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from s2p_gym.models.backbones import (
    ALEXNET,
    VGG16,
    BackboneSpec,
    TorchvisionFeatures,
    cached_weights_path,
    existing_file,
    file_sha256,
    find_backbone_weights,
    load_backbone_state_dict,
    read_state_dict,
)

__all__ = [
    "LPIPS",
    "LPIPS_BACKBONES",
    "LPIPSWeights",
    "find_lpips_lin_weights",
    "installed_lpips_package",
]

LPIPS_BACKBONES: dict[str, BackboneSpec] = {"alex": ALEXNET, "vgg": VGG16}
"""LPIPS's names for its backbones; ``alex`` is LPIPS's default (and its authors' advice for a
metric), ``vgg`` is closer to a perceptual loss."""

# v0.1's input scaling, (x - shift) / scale on images in [-1, 1].
_INPUT_SHIFT = (-0.030, -0.088, -0.188)
_INPUT_SCALE = (0.458, 0.448, 0.450)
# Keeps an all-zero feature vector from dividing by zero when normalised.
_NORM_EPS = 1e-10
# Frames per backbone forward in LPIPS.distance.
_CHUNK = 64


def _unit_channels(features: torch.Tensor) -> torch.Tensor:
    """Each pixel's feature vector divided by its norm over channels."""
    return features / (features.pow(2).sum(dim=1, keepdim=True).sqrt() + _NORM_EPS)


def _lin_weight_file(net: str) -> str:
    return f"weights/v0.1/{net}.pth"


def find_lpips_lin_weights(net: str, path: str | os.PathLike | None = None) -> Path | None:
    """The LPIPS v0.1 linear weights for ``net``: ``path`` when given (it must exist), else the
    file inside an installed ``lpips`` package, else ``None``. Nothing is imported or fetched."""
    _check_net(net)
    if path is not None and str(path):
        return existing_file(path, "LPIPS linear weights")
    package = installed_lpips_package()
    packaged = package / _lin_weight_file(net) if package is not None else None
    return packaged if packaged is not None and packaged.is_file() else None


def installed_lpips_package() -> Path | None:
    """The folder of an installed ``lpips`` package, found without importing it (importing it
    imports torchvision), or ``None``."""
    spec = importlib.util.find_spec("lpips")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0])


def _check_net(net: str) -> None:
    if net not in LPIPS_BACKBONES:
        raise ValueError(f"LPIPS net must be one of {sorted(LPIPS_BACKBONES)}, got {net!r}.")


def _read_lin_weights(path: Path, channels: list[int]) -> list[torch.Tensor]:
    # The lpips package names them lin<l>.model.<k>.weight (k = 1 behind its dropout layer).
    state = read_state_dict(path)
    weights = []
    for layer, width in enumerate(channels):
        found = [
            value
            for key, value in state.items()
            if key.startswith(f"lin{layer}.") and key.endswith(".weight")
        ]
        if len(found) != 1 or tuple(found[0].shape) != (1, width, 1, 1):
            raise ValueError(
                f"{path}: expected one lin{layer} weight of shape (1, {width}, 1, 1), found "
                f"{[tuple(v.shape) for v in found]}; is it the LPIPS v0.1 file for this net?"
            )
        if (found[0] < 0).any():
            raise ValueError(f"{path}: lin{layer} has negative weights; LPIPS's are >= 0.")
        weights.append(found[0].float())
    return weights


@dataclass(frozen=True)
class LPIPSWeights:
    """Which files an :class:`LPIPS` was loaded from, for the record of its figures."""

    net: str
    backbone: str
    backbone_sha256: str
    lin: str
    imagenet: bool
    """Whether the backbone file is torchvision's ImageNet one (its SHA-256 begins with the
    digits torchvision's file name carries); other weights give other, incomparable figures."""


class LPIPS(nn.Module):
    """The LPIPS distance with the backbone ``net`` (``"alex"`` or ``"vgg"``).

    Build it with weights from :meth:`from_local`; a bare ``LPIPS(net)`` has random backbone
    weights and unit linear weights, a meaningless metric that only tests use (``weights`` is
    then ``None``). Frozen and in eval mode.
    """

    def __init__(self, net: str = "alex") -> None:
        super().__init__()
        _check_net(net)
        self.net = net
        self.backbone = TorchvisionFeatures(LPIPS_BACKBONES[net])
        self.lin = nn.ParameterList(
            nn.Parameter(torch.ones(1, c, 1, 1)) for c in self.backbone.tap_channels
        )
        self.register_buffer("shift", torch.tensor(_INPUT_SHIFT).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor(_INPUT_SCALE).view(1, 3, 1, 1))
        self.weights: LPIPSWeights | None = None
        """The files :meth:`from_local` read."""
        self.requires_grad_(False)
        self.eval()

    @classmethod
    def from_local(
        cls,
        net: str = "alex",
        backbone: str | os.PathLike | None = None,
        lin: str | os.PathLike | None = None,
    ) -> LPIPS:
        """LPIPS with local weights (see the module docstring for where they are looked for).

        Raises ``FileNotFoundError`` naming what is missing and where it was looked for, and
        ``ValueError`` when a file does not hold the expected tensors.
        """
        _check_net(net)
        spec = LPIPS_BACKBONES[net]
        backbone_path = find_backbone_weights(spec, backbone)
        lin_path = find_lpips_lin_weights(net, lin)
        missing = []
        if backbone_path is None:
            missing.append(
                f"the {spec.name} ImageNet weights (looked for {cached_weights_path(spec)}; "
                "pass another path with --lpips-backbone)"
            )
        if lin_path is None:
            missing.append(
                f"the LPIPS linear weights ({_lin_weight_file(net)} of the lpips package: "
                "pip install lpips, or pass their path with --lpips-lin)"
            )
        if missing:
            raise FileNotFoundError("LPIPS needs " + " and ".join(missing) + ".")
        model = cls(net)
        model.backbone.load_state_dict(load_backbone_state_dict(spec, backbone_path))
        for parameter, weight in zip(
            model.lin, _read_lin_weights(lin_path, model.backbone.tap_channels), strict=True
        ):
            parameter.copy_(weight)
        sha256 = file_sha256(backbone_path)
        imagenet = sha256.startswith(spec.torchvision_sha256_prefix)
        if not imagenet:
            warnings.warn(
                f"{backbone_path} is not torchvision's {spec.torchvision_file} (SHA-256 "
                f"{sha256[:8]}...): LPIPS computed with it is not comparable with published "
                "figures.",
                stacklevel=2,
            )
        model.weights = LPIPSWeights(net, str(backbone_path), sha256, str(lin_path), imagenet)
        return model

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Distances ``(B,)`` between images ``x``, ``y`` of shape ``(B, 3, H, W)`` in [-1, 1]."""
        if x.shape != y.shape or x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(
                f"Expected two (B, 3, H, W) batches of one shape, got {tuple(x.shape)} and "
                f"{tuple(y.shape)}."
            )
        features_x = self.backbone((x - self.shift) / self.scale)
        features_y = self.backbone((y - self.shift) / self.scale)
        total = x.new_zeros(x.shape[0])
        for fx, fy, weight in zip(features_x, features_y, self.lin, strict=True):
            difference = _unit_channels(fx) - _unit_channels(fy)
            total = total + F.conv2d(difference.pow(2), weight).mean(dim=(1, 2, 3))
        return total

    @torch.inference_mode()
    def distance(self, predicted: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Per-frame distances ``(N,)`` between uint8 frames of shape ``(N, H, W, 3)``."""
        if predicted.shape != target.shape or predicted.ndim != 4 or predicted.shape[-1] != 3:
            raise ValueError(
                f"Expected two (N, H, W, 3) arrays of one shape, got {predicted.shape} and "
                f"{target.shape}."
            )
        if predicted.dtype != np.uint8 or target.dtype != np.uint8:
            raise ValueError(f"Expected uint8 frames, got {predicted.dtype} and {target.dtype}.")
        device = self.shift.device
        out = []
        for start in range(0, len(predicted), _CHUNK):
            pair = [
                torch.from_numpy(np.ascontiguousarray(a[start : start + _CHUNK]))
                .to(device)
                .permute(0, 3, 1, 2)
                .float()
                / 127.5
                - 1.0
                for a in (predicted, target)
            ]
            out.append(self(*pair).cpu().numpy())
        return np.concatenate(out) if out else np.empty(0, dtype=np.float32)
