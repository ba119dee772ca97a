"""The pixel encoder shared by the offline learners, and DrQ's random-shift augmentation.

Frames arrive as the loader stacks them: ``(B, 3k, H, W)`` uint8, oldest frame first. The
encoder is a small SLAC/DrQ-style convolutional net sized for CPUs: four 3x3 convolutions of
stride 2 (a 64 px frame becomes 4x4), then a linear layer to a ``feature_dim`` vector with
LayerNorm and tanh, as in DrQ: the bounded, normalised feature keeps the critic's inputs on
one scale whatever the image statistics.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["PixelEncoder", "random_shift", "to_float_pixels"]


def to_float_pixels(pixels: torch.Tensor) -> torch.Tensor:
    """uint8 ``[0, 255]`` -> float32 ``[-0.5, 0.5]`` (centred inputs train faster)."""
    return pixels.float().div_(255.0).sub_(0.5)


def random_shift(
    pixels: torch.Tensor, pad: int = 4, generator: torch.Generator | None = None
) -> torch.Tensor:
    """DrQ's augmentation: replicate-pad each image by ``pad`` and crop it back at random.

    Every image of the batch gets its own integer shift in ``[-pad, pad]`` along each axis
    (the same shift for all frames of one stack, so motion between frames is kept). Reading
    rows ``clamp(i + dy, 0, H - 1)`` is exactly a replicate pad followed by a crop, and needs
    neither the padded copy nor a float conversion: it works on uint8 and is one gather.

    Args:
        pixels: ``(B, C, H, W)``, any dtype.
        pad: The largest shift in pixels (4 as in DrQ for 84 px; also used here at 64 px).
        generator: Seeds the shifts; must live on the device of ``pixels`` (CPU generators
            are accepted for any device: the shifts are drawn on the CPU and moved).
    """
    if pad <= 0:
        return pixels
    batch, _, height, width = pixels.shape
    device = pixels.device
    gen_device = generator.device if generator is not None else torch.device("cpu")
    shifts = torch.randint(-pad, pad + 1, (batch, 2), generator=generator, device=gen_device).to(
        device
    )
    rows = (torch.arange(height, device=device)[None, :] + shifts[:, :1]).clamp_(0, height - 1)
    cols = (torch.arange(width, device=device)[None, :] + shifts[:, 1:]).clamp_(0, width - 1)
    batch_index = torch.arange(batch, device=device)[:, None, None]
    # Advanced indices on dims 0, 2, 3 around a slice give (B, H, W, C); move C back.
    shifted = pixels[batch_index, :, rows[:, :, None], cols[:, None, :]]
    return shifted.permute(0, 3, 1, 2).contiguous()


class PixelEncoder(nn.Module):
    """Frame stack -> ``feature_dim`` vector in ``(-1, 1)``.

    Args:
        in_channels: ``3 * frame_stack``.
        image_size: Side of the square frames (any size >= 16).
        channels: Channels of every convolution (32 as in DrQ).
        feature_dim: Size of the output feature (50 as in DrQ).
        layers: Number of stride-2 convolutions.
    """

    def __init__(
        self,
        in_channels: int,
        image_size: int,
        channels: int = 32,
        feature_dim: int = 50,
        layers: int = 4,
    ) -> None:
        super().__init__()
        self.in_channels, self.image_size = in_channels, image_size
        self.channels, self.feature_dim, self.layers = channels, feature_dim, layers
        convs: list[nn.Module] = []
        for layer in range(layers):
            convs += [
                nn.Conv2d(in_channels if layer == 0 else channels, channels, 3, 2, padding=1),
                nn.ReLU(inplace=True),
            ]
        self.convs = nn.Sequential(*convs, nn.Flatten())
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, in_channels, image_size, image_size)).shape[-1]
        self.convs.to(memory_format=torch.channels_last)
        self.head = nn.Sequential(
            nn.Linear(flat, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh()
        )

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """``(B, 3k, H, W)`` uint8 (or already-float ``[-0.5, 0.5]``) -> ``(B, feature_dim)``."""
        if pixels.dtype == torch.uint8:
            pixels = to_float_pixels(pixels)
        # oneDNN's CPU convolutions run fastest on channels-last tensors; GPUs do not mind.
        pixels = pixels.contiguous(memory_format=torch.channels_last)
        return self.head(self.convs(pixels))

    def config(self) -> dict:
        """Constructor arguments."""
        return {
            "in_channels": self.in_channels,
            "image_size": self.image_size,
            "channels": self.channels,
            "feature_dim": self.feature_dim,
            "layers": self.layers,
        }
