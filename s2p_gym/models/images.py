"""Conversions between uint8 HWC images (what environments and datasets hold) and model tensors.

The generator works on float32 ``(B, 3, H, W)`` tensors in ``[-1, 1]``: ``x = u / 127.5 - 1`` for
a uint8 value ``u``; the inverse clamps to ``[-1, 1]`` and rounds ``(x + 1) * 127.5``.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["to_model_images", "to_uint8_images"]


def to_model_images(images: np.ndarray | torch.Tensor) -> torch.Tensor:
    """uint8 ``(B, H, W, 3)`` (numpy array or tensor) -> float32 ``(B, 3, H, W)`` in ``[-1, 1]``.

    A tensor stays on its device; a numpy array becomes a CPU tensor.
    """
    if isinstance(images, np.ndarray):
        if images.dtype != np.uint8:
            raise ValueError(f"Expected uint8 images, got dtype {images.dtype}.")
        images = torch.from_numpy(np.ascontiguousarray(images))
    elif isinstance(images, torch.Tensor):
        if images.dtype != torch.uint8:
            raise ValueError(f"Expected uint8 images, got dtype {images.dtype}.")
    else:
        raise ValueError(f"Expected a numpy array or a tensor, got {type(images).__name__}.")
    if images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"Expected images of shape (B, H, W, 3), got {tuple(images.shape)}.")
    return images.permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0).contiguous()


def to_uint8_images(tensor: torch.Tensor) -> np.ndarray:
    """float ``(B, 3, H, W)`` in ``[-1, 1]`` -> uint8 numpy ``(B, H, W, 3)`` (clamped, rounded)."""
    if not isinstance(tensor, torch.Tensor):
        raise ValueError(f"Expected a tensor, got {type(tensor).__name__}.")
    if tensor.ndim != 4 or tensor.shape[1] != 3:
        raise ValueError(f"Expected a tensor of shape (B, 3, H, W), got {tuple(tensor.shape)}.")
    pixels = (tensor.detach().float().clamp(-1.0, 1.0) + 1.0).mul_(127.5).round_()
    return pixels.to(torch.uint8).permute(0, 2, 3, 1).contiguous().cpu().numpy()
