"""Multimodal affine transformation (MAT, paper section 3.1, eq. 4) and its SAT ablation.

``y = gamma(w, I) * (x - mu_c(x)) / sigma_c(x) + beta(w, I)`` where ``mu_c``, ``sigma_c`` are the
per-sample, per-channel statistics of ``x`` over space (instance norm, no learned affine), ``w`` is
the state latent spatially expanded to ``x``'s size and ``I`` the previous image resized to it.

Exact shortcut for the ``w`` half (docs/design.md, "CPU first"): the shared feature extractor
is a 3x3 conv over ``concat[expand(w), resize(I)]``. Split its kernel ``K = [K_w, K_I]``. The
expanded ``w`` is constant over space, and with *replicate* padding the padded map is still that
constant, so at every pixel ``sum_{kh,kw} K_w[:, :, kh, kw] @ w = (sum_{kh,kw} K_w) @ w``: a
linear map of ``w`` broadcast over space. Hence ``conv([expand(w), I]) = conv(I; K_I) +
(sum K_w) @ w + b`` exactly, and the ``(B, w_dim, H, W)`` expansion is never built.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.parametrizations import spectral_norm as _spectral_norm

__all__ = ["MAT", "resize_image"]


def resize_image(image: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear resize of ``(B, C, H, W)`` to ``size``; a no-op when the size already matches.

    ``antialias=True`` makes downsampling a proper triangle filter instead of sampling 4 pixels
    per output (which aliases the checkerboard floors badly at 8x8); for upsampling it equals
    plain bilinear interpolation.
    """
    if tuple(image.shape[-2:]) == tuple(size):
        return image
    return F.interpolate(image, size=size, mode="bilinear", align_corners=False, antialias=True)


class MAT(nn.Module):
    """Multimodal affine transformation: modulates ``x`` with ``gamma, beta`` from ``(w, image)``.

    Args:
        norm_channels: channels of the feature map ``x`` being normalised.
        w_dim: size of the state latent ``w``.
        hidden_channels: channels of the shared (multimodal) feature extractor.
        image_channels: channels of the conditioning image.
        use_image: ``False`` gives SAT (state affine transformation, paper ablation): the
            extractor sees only the expanded ``w``.
        spectral_norm: spectral normalisation on the three convs (the paper puts it on all the
            generator's convs).
    """

    def __init__(
        self,
        norm_channels: int,
        w_dim: int,
        hidden_channels: int = 64,
        image_channels: int = 3,
        use_image: bool = True,
        spectral_norm: bool = False,
    ) -> None:
        super().__init__()
        self.norm_channels = int(norm_channels)
        self.w_dim = int(w_dim)
        self.hidden_channels = int(hidden_channels)
        self.image_channels = int(image_channels)
        self.use_image = bool(use_image)
        in_channels = self.w_dim + (self.image_channels if self.use_image else 0)
        # Input channel order is [w, image]; replicate padding is what makes the shortcut exact.
        shared = nn.Conv2d(in_channels, hidden_channels, 3, padding=1, padding_mode="replicate")
        # The heads use zero padding as SPADE's do.
        gamma = nn.Conv2d(hidden_channels, norm_channels, 3, padding=1)
        beta = nn.Conv2d(hidden_channels, norm_channels, 3, padding=1)
        if spectral_norm:
            shared, gamma, beta = (_spectral_norm(m) for m in (shared, gamma, beta))
        self.shared, self.gamma, self.beta = shared, gamma, beta

    def _check(self, x: torch.Tensor, w: torch.Tensor, image: torch.Tensor | None) -> None:
        if x.ndim != 4 or x.shape[1] != self.norm_channels:
            raise ValueError(
                f"MAT expected x of shape (B, {self.norm_channels}, H, W), got {tuple(x.shape)}."
            )
        if w.shape != (x.shape[0], self.w_dim):
            raise ValueError(
                f"MAT expected w of shape ({x.shape[0]}, {self.w_dim}), got {tuple(w.shape)}."
            )
        if self.use_image:
            if image is None:
                raise ValueError("MAT with use_image=True needs the conditioning image.")
            if image.ndim != 4 or image.shape[:2] != (x.shape[0], self.image_channels):
                raise ValueError(
                    f"MAT expected an image of shape ({x.shape[0]}, {self.image_channels}, H, W), "
                    f"got {tuple(image.shape)}."
                )

    def shared_features(
        self, x: torch.Tensor, w: torch.Tensor, image: torch.Tensor | None
    ) -> torch.Tensor:
        """ReLU(shared conv) features ``(B, hidden, H, W)`` via the exact linear-in-``w`` trick."""
        self._check(x, w, image)
        batch, _, height, width = x.shape
        # One access: under spectral norm in training mode each access runs a power iteration.
        kernel = self.shared.weight
        bias = self.shared.bias
        # (sum over the 3x3 taps of K_w) @ w + b: the conv of the spatially constant w map.
        w_term = F.linear(w, kernel[:, : self.w_dim].sum(dim=(2, 3)), bias)
        if not self.use_image:
            return F.relu(w_term)[:, :, None, None].expand(batch, -1, height, width)
        image = resize_image(image, (height, width)).to(kernel.dtype)
        image_term = F.conv2d(F.pad(image, (1, 1, 1, 1), mode="replicate"), kernel[:, self.w_dim :])
        return F.relu(image_term + w_term[:, :, None, None])

    def shared_features_reference(
        self, x: torch.Tensor, w: torch.Tensor, image: torch.Tensor | None
    ) -> torch.Tensor:
        """The same features computed the plain way: one replicate-padded conv over the explicit
        concatenation ``[w expanded to x's size, resized image]`` (slow; for tests)."""
        self._check(x, w, image)
        batch, _, height, width = x.shape
        inputs = [w[:, :, None, None].expand(batch, self.w_dim, height, width)]
        if self.use_image:
            inputs.append(resize_image(image, (height, width)).to(w.dtype))
        return F.relu(self.shared(torch.cat(inputs, dim=1)))

    def forward(
        self, x: torch.Tensor, w: torch.Tensor, image: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``norm(x) * (1 + gamma) + beta`` for ``x (B, C, H, W)``, ``w (B, w_dim)``,
        ``image (B, 3, H', W')`` (resized to ``H, W``; ignored by SAT)."""
        hidden = self.shared_features(x, w, image)
        # Parameter-free instance norm: (x - mu_c) / sigma_c over each sample's H, W.
        normalized = F.instance_norm(x, eps=1e-5)
        # SPADE's form: the scale is (1 + gamma) so a zero-initialised-ish gamma starts near the
        # identity; the paper's eq. 4 writes gamma directly, the two differ only by that offset.
        return normalized * (1.0 + self.gamma(hidden)) + self.beta(hidden)
