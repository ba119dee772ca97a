"""Latent mapping ``g: S -> W`` (paper section 3.1): StyleGAN's mapping network.

An MLP with pixel-wise (channel) normalisation of its input and equalised learning rate. The
authors credit StyleGAN.pytorch for this part.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["PixelNorm", "EqualizedLinear", "MappingNetwork"]


class PixelNorm(nn.Module):
    """``x / sqrt(mean_c(x^2) + eps)`` over the feature axis (StyleGAN's pixel norm)."""

    def __init__(self, eps: float = 1e-8) -> None:
        super().__init__()
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalises each vector of ``(B, C, ...)`` along ``C`` to unit root-mean-square."""
        return x * torch.rsqrt(x.pow(2).mean(dim=1, keepdim=True) + self.eps)


class EqualizedLinear(nn.Module):
    """Linear layer with StyleGAN's equalised learning rate.

    The stored weight is ``~ N(0, 1) / lr_multiplier`` and is scaled at run time by
    ``lr_multiplier / sqrt(in_features)``: the effective weight starts He-like
    (``N(0, 1/in_features)``) while Adam's step on the stored parameter, being scale-free, moves
    the effective weight ``lr_multiplier`` times slower. The bias is stored as
    ``bias_init / lr_multiplier`` and scaled by ``lr_multiplier`` for the same reason, so its
    effective initial value is ``bias_init``.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        lr_multiplier: float = 1.0,
        bias_init: float = 0.0,
    ) -> None:
        super().__init__()
        if lr_multiplier <= 0:
            raise ValueError(f"lr_multiplier must be > 0, got {lr_multiplier}.")
        self.in_features = int(in_features)
        self.out_features = int(out_features)
        self.lr_multiplier = float(lr_multiplier)
        self.weight = nn.Parameter(torch.randn(out_features, in_features) / lr_multiplier)
        self.bias = nn.Parameter(torch.full((out_features,), bias_init / lr_multiplier))
        self.weight_gain = lr_multiplier / math.sqrt(in_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x @ (w * gain)^T + b * lr_multiplier``."""
        return F.linear(x, self.weight * self.weight_gain, self.bias * self.lr_multiplier)

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, out_features={self.out_features}, "
            f"lr_multiplier={self.lr_multiplier}"
        )


class MappingNetwork(nn.Module):
    """``PixelNorm`` on the input, then ``num_layers`` x (``EqualizedLinear`` + LeakyReLU 0.2).

    ``normalize_input=False`` drops the input ``PixelNorm``: it suits StyleGAN's Gaussian ``z``,
    whose length carries no meaning, but it divides a bare state by its root-mean-square and so
    erases the state's overall magnitude (``s`` and ``2 s`` would map to the same ``w``).

    As in StyleGAN2's ``bias_act``, each LeakyReLU output is multiplied by ``sqrt(2)``: without
    this gain the activations shrink by about ``sqrt(2 / (1 + 0.2^2))`` per layer, so eight layers
    of He-initialised weights would leave ``w`` about 14x smaller than its input.
    """

    activation_gain = math.sqrt(2.0)

    def __init__(
        self,
        in_dim: int,
        w_dim: int = 256,
        num_layers: int = 8,
        lr_multiplier: float = 0.01,
        normalize_input: bool = True,
    ) -> None:
        super().__init__()
        if in_dim < 1 or w_dim < 1 or num_layers < 1:
            raise ValueError(
                f"MappingNetwork needs in_dim, w_dim, num_layers >= 1; got {in_dim}, {w_dim}, "
                f"{num_layers}."
            )
        self.in_dim, self.w_dim, self.num_layers = int(in_dim), int(w_dim), int(num_layers)
        self.norm = PixelNorm() if normalize_input else nn.Identity()
        dims = [in_dim] + [w_dim] * num_layers
        self.layers = nn.ModuleList(
            EqualizedLinear(dims[i], dims[i + 1], lr_multiplier=lr_multiplier)
            for i in range(num_layers)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, in_dim)`` -> latent ``w`` of shape ``(B, w_dim)``."""
        x = self.norm(x)
        for layer in self.layers:
            x = F.leaky_relu(layer(x), 0.2) * self.activation_gain
        return x
