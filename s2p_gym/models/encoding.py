"""State pre-processing: standardisation, then NeRF-style positional encoding (paper eq. 5).

The encoding is applied per state component ``x``::

    psi(x) = (x, sin(2^0 pi x), cos(2^0 pi x), ..., sin(2^{L-1} pi x), cos(2^{L-1} pi x))

With ``L = 10`` and the input kept this is ``21 x`` the state dimension (paper appendix A).
High frequencies alias on raw (unscaled) states, hence the :class:`StateNormalizer` first.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

__all__ = ["MIN_STD", "PositionalEncoding", "StateNormalizer", "constant_safe_std"]

# Below this a state component counts as constant in the data (MOPO's StandardScaler rule).
MIN_STD = 1e-6


def constant_safe_std(std: np.ndarray) -> np.ndarray:
    """``std`` with each component below :data:`MIN_STD` replaced by 1.

    A component that never moved in the data is centred but not scaled: dividing by a std near
    0 would turn any later deviation (a state the data never showed) into values of 1e6, which
    the encoding's sines map to noise and which swamp every other component.
    """
    std = np.asarray(std, dtype=np.float64)
    return np.where(std < MIN_STD, 1.0, std)


class PositionalEncoding(nn.Module):
    """``x -> (x, sin(2^k pi x), cos(2^k pi x))``, ``k = 0..L-1``, per component of the last axis.

    Output layout along the last axis: ``[x, sin(f_0 x), cos(f_0 x), sin(f_1 x), cos(f_1 x), ...]``
    where each entry is a block of ``input_dim`` values and ``f_k = 2^k pi``.
    """

    def __init__(self, num_frequencies: int = 10, include_input: bool = True) -> None:
        super().__init__()
        if num_frequencies < 0:
            raise ValueError(f"num_frequencies must be >= 0, got {num_frequencies}.")
        self.num_frequencies = int(num_frequencies)
        self.include_input = bool(include_input)
        # A buffer so the frequencies follow the module's device and dtype.
        frequencies = math.pi * 2.0 ** torch.arange(self.num_frequencies, dtype=torch.float32)
        self.register_buffer("frequencies", frequencies, persistent=False)

    def output_dim(self, input_dim: int) -> int:
        """Encoded size for an input of ``input_dim`` components."""
        return input_dim * (2 * self.num_frequencies + int(self.include_input))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Encodes ``(..., D)`` into ``(..., output_dim(D))``."""
        parts = [x] if self.include_input else []
        if self.num_frequencies:
            # (..., 1, D) * (L, 1) -> (..., L, D): every frequency times every component.
            angles = x.unsqueeze(-2) * self.frequencies.to(x.dtype).unsqueeze(-1)
            # Interleave sin and cos per frequency: (..., L, 2, D) -> (..., 2 L D).
            waves = torch.stack((torch.sin(angles), torch.cos(angles)), dim=-2)
            parts.append(waves.flatten(-3))
        if not parts:
            raise ValueError("PositionalEncoding with no frequencies and no input is empty.")
        return torch.cat(parts, dim=-1)


class StateNormalizer(nn.Module):
    """Standardises states: ``(s - mean) / std`` with dataset statistics held as buffers.

    The buffers start as the identity (mean 0, std 1) and travel with the module's state dict, so
    a saved generator carries the statistics it was trained with.
    """

    def __init__(self, state_dim: int) -> None:
        super().__init__()
        if state_dim < 1:
            raise ValueError(f"state_dim must be >= 1, got {state_dim}.")
        self.state_dim = int(state_dim)
        self.register_buffer("mean", torch.zeros(self.state_dim))
        self.register_buffer("std", torch.ones(self.state_dim))

    @torch.no_grad()
    def set_statistics(
        self, mean: np.ndarray | torch.Tensor, std: np.ndarray | torch.Tensor
    ) -> None:
        """Sets the statistics; a component with ``std`` below :data:`MIN_STD` (constant in the
        data) gets std 1, see :func:`constant_safe_std`."""
        mean_t, std_t = (
            torch.as_tensor(value.detach().cpu() if torch.is_tensor(value) else np.asarray(value))
            .to(torch.float32)
            .reshape(-1)
            for value in (mean, std)
        )
        for name, value in (("mean", mean_t), ("std", std_t)):
            if value.numel() != self.state_dim:
                raise ValueError(
                    f"State {name} must have {self.state_dim} entries, got {value.numel()}."
                )
            if not torch.isfinite(value).all():
                raise ValueError(f"State {name} contains NaN or inf.")
        self.mean.copy_(mean_t)
        self.std.copy_(torch.from_numpy(constant_safe_std(std_t.numpy())).to(torch.float32))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """``(..., state_dim)`` -> standardised ``(..., state_dim)``."""
        return (state - self.mean) / self.std
