"""Image-quality metrics that need no pretrained weights: PSNR and SSIM on uint8 frames.

Both follow the usual definitions (SSIM: Wang et al. 2004, an 11-tap Gaussian window with
sigma 1.5, K1 = 0.01, K2 = 0.03, data range 255, computed per channel and averaged), so the
numbers compare with those of the paper's Table 7 and of scikit-image's defaults with
``gaussian_weights=True``.

Both take an optional ``region`` ``(N, H, W)`` bool mask: PSNR is then the mean squared error
over the region's pixels, SSIM the mean of the SSIM map over the window positions centred in
the region; a frame with an empty region (nothing to score) gives NaN.
"""

from __future__ import annotations

import numpy as np

__all__ = ["dilate", "psnr", "ssim"]

_DATA_RANGE = 255.0
_MAX_PSNR = 100.0  # PSNR of identical frames is infinite; report this cap instead.


def _check_pair(predicted: np.ndarray, target: np.ndarray) -> None:
    if predicted.shape != target.shape:
        raise ValueError(f"Shapes differ: {predicted.shape} vs {target.shape}.")
    if predicted.dtype != np.uint8 or target.dtype != np.uint8:
        raise ValueError(f"Expected uint8 frames, got {predicted.dtype} and {target.dtype}.")
    if predicted.ndim not in (3, 4) or predicted.shape[-1] != 3:
        raise ValueError(f"Expected (H, W, 3) or (N, H, W, 3) frames, got {predicted.shape}.")


def _check_region(region: np.ndarray | None, frames: np.ndarray) -> np.ndarray | None:
    if region is None:
        return None
    region = np.asarray(region)
    if region.ndim == 2:
        region = region[None]
    if region.dtype != bool or region.shape != frames.shape[:3]:
        raise ValueError(
            f"Expected a bool region of shape {frames.shape[:3]}, got {region.dtype} "
            f"{region.shape}."
        )
    return region


def dilate(region: np.ndarray, pixels: int) -> np.ndarray:
    """``(N, H, W)`` bool masks grown by ``pixels`` in every direction (a square window)."""
    if pixels < 0:
        raise ValueError(f"pixels must be >= 0, got {pixels}.")
    height, width = region.shape[-2:]
    padded = np.pad(region, [(0, 0)] * (region.ndim - 2) + [(pixels, pixels)] * 2)
    grown = np.zeros_like(region)
    for dy in range(2 * pixels + 1):
        for dx in range(2 * pixels + 1):
            grown |= padded[..., dy : dy + height, dx : dx + width]
    return grown


def psnr(predicted: np.ndarray, target: np.ndarray, region: np.ndarray | None = None) -> np.ndarray:
    """Per-frame PSNR in dB: ``10 log10(255^2 / MSE)``, capped at 100 dB for exact copies."""
    _check_pair(predicted, target)
    if predicted.ndim == 3:
        predicted, target = predicted[None], target[None]
    region = _check_region(region, predicted)
    error = ((predicted.astype(np.float64) - target.astype(np.float64)) ** 2).mean(axis=-1)
    if region is None:
        mse = error.reshape(len(error), -1).mean(axis=1)
    else:
        counts = region.reshape(len(region), -1).sum(axis=1)
        total = (error * region).reshape(len(error), -1).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mse = np.where(counts > 0, total / np.maximum(counts, 1), np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        values = 10.0 * np.log10(_DATA_RANGE**2 / mse)
    return np.minimum(values, _MAX_PSNR)


def _gaussian_window(size: int = 11, sigma: float = 1.5) -> np.ndarray:
    offsets = np.arange(size) - (size - 1) / 2
    kernel = np.exp(-(offsets**2) / (2 * sigma**2))
    return kernel / kernel.sum()


def _filter(images: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Separable 'valid' Gaussian filtering over axes 1 and 2 of (N, H, W, C) arrays."""
    size = len(kernel)
    height, width = images.shape[1] - size + 1, images.shape[2] - size + 1
    rows = sum(kernel[i] * images[:, i : i + height] for i in range(size))
    return sum(kernel[j] * rows[:, :, j : j + width] for j in range(size))


def ssim(predicted: np.ndarray, target: np.ndarray, region: np.ndarray | None = None) -> np.ndarray:
    """Per-frame SSIM (mean over the valid window positions and the channels)."""
    _check_pair(predicted, target)
    if predicted.ndim == 3:
        predicted, target = predicted[None], target[None]
    region = _check_region(region, predicted)
    x, y = predicted.astype(np.float64), target.astype(np.float64)
    kernel = _gaussian_window()
    c1, c2 = (0.01 * _DATA_RANGE) ** 2, (0.03 * _DATA_RANGE) ** 2
    mu_x, mu_y = _filter(x, kernel), _filter(y, kernel)
    # Unbiased (sample) covariance, as scikit-image does with gaussian_weights.
    n = len(kernel) ** 2
    correction = n / (n - 1)
    var_x = (_filter(x * x, kernel) - mu_x**2) * correction
    var_y = (_filter(y * y, kernel) - mu_y**2) * correction
    cov = (_filter(x * y, kernel) - mu_x * mu_y) * correction
    numerator = (2 * mu_x * mu_y + c1) * (2 * cov + c2)
    denominator = (mu_x**2 + mu_y**2 + c1) * (var_x + var_y + c2)
    similarity = (numerator / denominator).mean(axis=-1)  # (N, H', W'), channels averaged
    if region is None:
        return similarity.reshape(len(x), -1).mean(axis=1)
    # A 'valid' window position (i, j) is centred on pixel (i + half, j + half).
    half = len(kernel) // 2
    inside = region[:, half : half + similarity.shape[1], half : half + similarity.shape[2]]
    counts = inside.reshape(len(x), -1).sum(axis=1)
    total = (similarity * inside).reshape(len(x), -1).sum(axis=1)
    return np.where(counts > 0, total / np.maximum(counts, 1), np.nan)
