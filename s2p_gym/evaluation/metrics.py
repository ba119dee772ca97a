"""Image-quality metrics that need no pretrained weights: PSNR and SSIM on uint8 frames.

Both follow the usual definitions (SSIM: Wang et al. 2004, an 11-tap Gaussian window with
sigma 1.5, K1 = 0.01, K2 = 0.03, data range 255, computed per channel and averaged), so the
numbers compare with those of the paper's Table 7 and of scikit-image's defaults with
``gaussian_weights=True``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["psnr", "ssim"]

_DATA_RANGE = 255.0
_MAX_PSNR = 100.0  # PSNR of identical frames is infinite; report this cap instead.


def _check_pair(predicted: np.ndarray, target: np.ndarray) -> None:
    if predicted.shape != target.shape:
        raise ValueError(f"Shapes differ: {predicted.shape} vs {target.shape}.")
    if predicted.dtype != np.uint8 or target.dtype != np.uint8:
        raise ValueError(f"Expected uint8 frames, got {predicted.dtype} and {target.dtype}.")
    if predicted.ndim not in (3, 4) or predicted.shape[-1] != 3:
        raise ValueError(f"Expected (H, W, 3) or (N, H, W, 3) frames, got {predicted.shape}.")


def psnr(predicted: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-frame PSNR in dB: ``10 log10(255^2 / MSE)``, capped at 100 dB for exact copies."""
    _check_pair(predicted, target)
    predicted, target = np.atleast_3d(predicted), np.atleast_3d(target)
    if predicted.ndim == 3:
        predicted, target = predicted[None], target[None]
    error = (predicted.astype(np.float64) - target.astype(np.float64)) ** 2
    mse = error.reshape(len(error), -1).mean(axis=1)
    with np.errstate(divide="ignore"):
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


def ssim(predicted: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-frame SSIM (mean over the valid window positions and the channels)."""
    _check_pair(predicted, target)
    if predicted.ndim == 3:
        predicted, target = predicted[None], target[None]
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
    return (numerator / denominator).reshape(len(x), -1).mean(axis=1)
