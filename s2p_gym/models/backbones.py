"""ImageNet conv stacks laid out as torchvision's ``<model>().features``, for what needs
pretrained features: the VGG19 perceptual loss (:mod:`.losses`) and the LPIPS metric
(:mod:`s2p_gym.evaluation.lpips`).

No weights are bundled and nothing is downloaded. Module ``features.<i>`` matches torchvision's
index ``i``, so the ``features.*`` entries of torchvision's state dict (the file torchvision's
cache keeps under ``$TORCH_HOME/hub/checkpoints``) load as they are; ``.pth`` files are read with
``torch.load(weights_only=True)`` only, never a general unpickle.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

__all__ = [
    "ALEXNET",
    "VGG16",
    "VGG19",
    "BackboneSpec",
    "TorchvisionFeatures",
    "cached_weights_path",
    "existing_file",
    "file_sha256",
    "find_backbone_weights",
    "load_backbone_state_dict",
    "read_state_dict",
    "torch_home",
]

# A layer spec: (out_channels, kernel, stride, padding) is a conv followed by a ReLU (two
# modules, as in torchvision); ("M", kernel, stride) is a max pool.
Layer = tuple[int, int, int, int] | tuple[str, int, int]


def _vgg(*channels: int | str) -> tuple[Layer, ...]:
    # VGG: every conv 3x3, stride 1, padding 1; every pool 2x2, stride 2.
    return tuple(("M", 2, 2) if c == "M" else (int(c), 3, 1, 1) for c in channels)


@dataclass(frozen=True)
class BackboneSpec:
    """One torchvision conv stack, cut after its last tapped ReLU."""

    name: str
    layers: tuple[Layer, ...]
    taps: tuple[int, ...]
    """Indices in ``features`` of the ReLUs whose outputs ``forward`` returns."""
    tap_names: tuple[str, ...]
    torchvision_file: str
    """The file name torchvision's weight cache gives this model's ImageNet weights; the 8 hex
    digits before ``.pth`` begin the file's SHA-256."""

    @property
    def torchvision_sha256_prefix(self) -> str:
        """The start of the SHA-256 of torchvision's ImageNet weights file."""
        return self.torchvision_file.rsplit("-", 1)[1].split(".")[0]

    @property
    def min_image_size(self) -> int:
        """The smallest square input every layer accepts (each map at least 1 x 1, each pool's
        input at least its kernel)."""
        size = 1
        for layer in reversed(self.layers):
            if layer[0] == "M":
                _, kernel, stride = layer
                size = (size - 1) * stride + kernel
            else:
                _, kernel, stride, padding = layer
                size = max((size - 1) * stride + kernel - 2 * padding, 1)
        return size


VGG19 = BackboneSpec(
    name="vgg19",
    layers=_vgg(64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M", 512),
    taps=(1, 6, 11, 20, 29),
    tap_names=("relu1_1", "relu2_1", "relu3_1", "relu4_1", "relu5_1"),
    torchvision_file="vgg19-dcbbe8e4.pth",
)
VGG16 = BackboneSpec(
    name="vgg16",
    layers=_vgg(64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512),
    taps=(3, 8, 15, 22, 29),
    tap_names=("relu1_2", "relu2_2", "relu3_3", "relu4_3", "relu5_3"),
    torchvision_file="vgg16-397923af.pth",
)
ALEXNET = BackboneSpec(
    name="alexnet",
    layers=(
        (64, 11, 4, 2),
        ("M", 3, 2),
        (192, 5, 1, 2),
        ("M", 3, 2),
        (384, 3, 1, 1),
        (256, 3, 1, 1),
        (256, 3, 1, 1),
    ),
    taps=(1, 4, 7, 9, 11),
    tap_names=("relu1", "relu2", "relu3", "relu4", "relu5"),
    torchvision_file="alexnet-owt-7be5be79.pth",
)


class TorchvisionFeatures(nn.Module):
    """The conv stack of ``spec`` as ``self.features``; ``forward`` returns the tapped ReLU maps.

    Inputs are whatever the weights expect (ImageNet-normalised RGB for torchvision's); the
    callers normalise.
    """

    def __init__(self, spec: BackboneSpec) -> None:
        super().__init__()
        self.spec = spec
        layers: list[nn.Module] = []
        in_channels = 3
        for layer in spec.layers:
            if layer[0] == "M":
                layers.append(nn.MaxPool2d(kernel_size=layer[1], stride=layer[2]))
            else:
                out_channels, kernel, stride, padding = layer
                layers += [
                    nn.Conv2d(in_channels, out_channels, kernel, stride=stride, padding=padding),
                    # In place is safe: no tapped ReLU feeds an in-place module.
                    nn.ReLU(inplace=True),
                ]
                in_channels = out_channels
        self.features = nn.Sequential(*layers)
        if len(self.features) != spec.taps[-1] + 1:
            raise ValueError(f"{spec.name}: the last tap must be the last layer.")
        if not all(isinstance(self.features[i], nn.ReLU) for i in spec.taps):
            raise ValueError(f"{spec.name}: every tap must be a ReLU.")

    @property
    def tap_channels(self) -> list[int]:
        """Channels of each returned feature map."""
        channels, out = 3, []
        for index, layer in enumerate(self.features):
            if isinstance(layer, nn.Conv2d):
                channels = layer.out_channels
            if index in self.spec.taps:
                out.append(channels)
        return out

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``(B, 3, H, W)`` -> the tapped ReLU feature maps, shallowest first."""
        if min(x.shape[-2:]) < self.spec.min_image_size:
            raise ValueError(
                f"{self.spec.name} needs images of at least {self.spec.min_image_size} px a "
                f"side, got {tuple(x.shape[-2:])}."
            )
        outputs = []
        for index, layer in enumerate(self.features):
            x = layer(x)
            if index in self.spec.taps:
                outputs.append(x)
        return outputs


def torch_home() -> Path:
    """torch.hub's cache root: ``$TORCH_HOME``, else ``$XDG_CACHE_HOME/torch``, else
    ``~/.cache/torch``."""
    if os.environ.get("TORCH_HOME"):
        return Path(os.environ["TORCH_HOME"]).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join("~", ".cache")
    return Path(cache).expanduser() / "torch"


def cached_weights_path(spec: BackboneSpec) -> Path:
    """Where torchvision's cache keeps ``spec``'s ImageNet weights."""
    return torch_home() / "hub" / "checkpoints" / spec.torchvision_file


def find_backbone_weights(spec: BackboneSpec, path: str | os.PathLike | None = None) -> Path | None:
    """Locates ``spec``'s weights without downloading anything.

    An explicit ``path`` must exist (else ``FileNotFoundError``); otherwise torchvision's cache
    file (:func:`cached_weights_path`) is used when present; else ``None``.
    """
    if path is not None and str(path):
        return existing_file(path, f"{spec.name} weights")
    cached = cached_weights_path(spec)
    return cached if cached.is_file() else None


def existing_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a ``Path`` when it is a file, else ``FileNotFoundError`` naming ``what``."""
    candidate = Path(path).expanduser()
    if not candidate.is_file():
        raise FileNotFoundError(f"{what} file {candidate} does not exist.")
    return candidate


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """A ``.safetensors`` or ``.pth``/``.pt`` state dict (the latter via
    ``torch.load(weights_only=True)``, which refuses anything but tensors and containers)."""
    path = Path(path)
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path))
    elif path.suffix in (".pth", ".pt"):
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    else:
        raise ValueError(f"Unsupported weights format {path.suffix!r}: use .safetensors or .pth.")
    if not isinstance(state, dict):
        raise ValueError(f"{path} does not hold a state dict.")
    return state


def load_backbone_state_dict(
    spec: BackboneSpec, path: str | os.PathLike
) -> dict[str, torch.Tensor]:
    """The ``features.*`` tensors of ``spec`` from a torchvision state dict at ``path``; keys
    past the last tap (deeper convs, the classifier) are dropped, missing ones refused."""
    state = read_state_dict(path)
    with torch.device("meta"):  # shapes only, no random initialisation
        wanted = TorchvisionFeatures(spec).state_dict()
    missing = sorted(set(wanted) - set(state))
    if missing:
        raise ValueError(
            f"{path} lacks {spec.name} entries {missing[:4]}{'...' if len(missing) > 4 else ''}"
            f": expected torchvision's {spec.name}().state_dict() ({spec.torchvision_file})."
        )
    for key, expected in wanted.items():
        if tuple(state[key].shape) != tuple(expected.shape):
            raise ValueError(
                f"{path}: {key} has shape {tuple(state[key].shape)}, {spec.name} expects "
                f"{tuple(expected.shape)}."
            )
    return {key: state[key] for key in wanted}
