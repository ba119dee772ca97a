"""The generator's blocks: SPADE's ResnetBlock with SPADE replaced by MAT (appendix A), and the
optional first-layer encoder of the previous image (section 3.1)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.parametrizations import spectral_norm as _spectral_norm

from s2p_gym.models.norm import MAT

__all__ = ["ImageEncoder", "MATResBlock"]


class ImageEncoder(nn.Module):
    """Encodes ``I_{t-1}`` to the generator's first feature map (paper section 3.1: "at the
    first layer, the input image and the state are projected to the feature space via
    convolution and MLP encoders").

    A 3x3 conv to ``channels[-1]`` at full resolution, then one stride-2 3x3 conv per generator
    block, ``channels[k + 1] -> channels[k]``, LeakyReLU 0.2 after each but the last. A stride-2
    conv with padding 1 maps a side ``n`` to ``ceil(n / 2)``, the inverse of the generator's
    plan, so the output has the first feature map's shape for every image size.

    Args:
        channels: the generator's channels (first feature map, then each block's output).
        in_channels: channels of the encoded image (3, plus the body maps with ``pose_maps``).
        spectral_norm: spectral normalisation on every conv, as on the generator's.
    """

    def __init__(
        self, channels: list[int], in_channels: int = 3, spectral_norm: bool = True
    ) -> None:
        super().__init__()
        norm = _spectral_norm if spectral_norm else (lambda module: module)
        layers = [norm(nn.Conv2d(in_channels, channels[-1], 3, padding=1))]
        for k in range(len(channels) - 2, -1, -1):
            layers.append(norm(nn.Conv2d(channels[k + 1], channels[k], 3, stride=2, padding=1)))
        self.convs = nn.ModuleList(layers)

    def features(self, image: torch.Tensor) -> list[torch.Tensor]:
        """Every conv's output, full resolution first: ``channels[-1]`` at ``S``, then
        ``channels[k]`` at ``ceil(S / 2^(n - k))``; the last is :meth:`forward`'s."""
        x, outputs = image, []
        for index, conv in enumerate(self.convs):
            x = conv(x if index == 0 else F.leaky_relu(x, 0.2))
            outputs.append(x)
        return outputs

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """``(B, C, S, S)`` in ``[-1, 1]`` -> ``(B, channels[0], start, start)``."""
        return self.features(image)[-1]


class MATResBlock(nn.Module):
    """Pre-activation residual block modulated by MAT.

    ``dx = conv_1(lrelu(MAT_1(conv_0(lrelu(MAT_0(x))))))`` with 3x3 convs and LeakyReLU 0.2;
    the shortcut is ``conv_s(MAT_s(x))`` (1x1, no bias) when the channel counts differ, else
    ``x``; the output is ``shortcut + dx``. As in SPADE the middle width is
    ``min(in_channels, out_channels)``.

    Args:
        in_channels, out_channels: feature channels in and out.
        w_dim: size of the state latent.
        hidden_channels: width of each MAT's shared feature extractor.
        image_channels: channels of the conditioning image (I_{t-1} and any body maps).
        use_image: ``False`` gives the SAT ablation.
        spectral_norm: spectral normalisation on ``conv_0``, ``conv_1``, ``conv_s`` and, since the
            paper normalises every generator conv, on the MAT convs too.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        w_dim: int,
        hidden_channels: int = 64,
        image_channels: int = 3,
        use_image: bool = True,
        spectral_norm: bool = True,
    ) -> None:
        super().__init__()
        self.in_channels, self.out_channels = int(in_channels), int(out_channels)
        self.learned_shortcut = in_channels != out_channels
        middle = min(in_channels, out_channels)
        sn = _spectral_norm if spectral_norm else (lambda module: module)
        mat_kwargs = {
            "w_dim": w_dim,
            "hidden_channels": hidden_channels,
            "image_channels": image_channels,
            "use_image": use_image,
            "spectral_norm": spectral_norm,
        }
        self.conv_0 = sn(nn.Conv2d(in_channels, middle, 3, padding=1))
        self.conv_1 = sn(nn.Conv2d(middle, out_channels, 3, padding=1))
        self.norm_0 = MAT(in_channels, **mat_kwargs)
        self.norm_1 = MAT(middle, **mat_kwargs)
        if self.learned_shortcut:
            self.conv_s = sn(nn.Conv2d(in_channels, out_channels, 1, bias=False))
            self.norm_s = MAT(in_channels, **mat_kwargs)

    def forward(
        self, x: torch.Tensor, w: torch.Tensor, image: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``x (B, in, H, W)``, ``w (B, w_dim)``, ``image (B, 3, h, w)`` -> ``(B, out, H, W)``."""
        shortcut = self.conv_s(self.norm_s(x, w, image)) if self.learned_shortcut else x
        dx = self.conv_0(F.leaky_relu(self.norm_0(x, w, image), 0.2))
        dx = self.conv_1(F.leaky_relu(self.norm_1(dx, w, image), 0.2))
        return shortcut + dx
