"""Fast generator stepping for the synthetic env and augmentation.

:meth:`S2PGenerator.generate` is the reference: float32, eager, one trajectory batch at a time.
The synthetic env steps the generator once per imagined transition, so its cost is the
synthetic env's cost. :class:`FrameRenderer` wraps a generator with CPU speed-ups that change
either nothing of the maths or only its rounding:

- channels-last memory layout and ``torch.compile``: the same float32 maths, fused;
- bfloat16 autocast: convolutions in bfloat16 (8 significant bits), faster on CPUs with
  AVX-512 BF16 / AMX (Intel Sapphire Rapids and later) and on GPUs; elsewhere it can be slower
  than float32.

``torch.compile`` costs one to two minutes of compilation at the first call, worth it for
augmentation runs, not for a ten-step rollout. ``benchmarks/generator_throughput.py`` measures
each mode (docs/results/throughput.md).
"""

from __future__ import annotations

import torch

from s2p_gym.devices import PRECISIONS, autocast, resolve_precision
from s2p_gym.models.generator import S2PGenerator

__all__ = ["PRECISIONS", "FrameRenderer"]


class FrameRenderer:
    """``frame_t = G(s_t, frame_{t-1})`` on batched tensors, with optional speed-ups.

    Args:
        generator: a trained :class:`S2PGenerator` (moved to eval mode).
        precision: ``"fp32"`` (exact), ``"bf16"`` (autocast; see the module docstring) or
            ``"auto"`` (bf16 where the hardware supports it, see
            :func:`~s2p_gym.devices.resolve_precision`).
        compile: wrap the generator in ``torch.compile`` (slow first call, faster after).
    """

    def __init__(
        self, generator: S2PGenerator, precision: str = "fp32", compile: bool = False
    ) -> None:
        self.generator = generator.eval()
        self.device = generator.device
        self.precision = resolve_precision(precision, self.device)
        # channels-last lets oneDNN pick its blocked convolution kernels on CPU; it changes
        # the memory layout only, never the values.
        self._memory_format = (
            torch.channels_last if self.device.type == "cpu" else torch.contiguous_format
        )
        self.generator.to(memory_format=self._memory_format)
        self._model = torch.compile(self.generator) if compile else self.generator

    @property
    def image_size(self) -> int:
        """Side of the frames the generator produces."""
        return self.generator.config.image_size

    @property
    def state_dim(self) -> int:
        """Size of the states the generator is conditioned on."""
        return self.generator.config.state_dim

    def __call__(
        self, states: torch.Tensor, previous: torch.Tensor, camera: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Raw states ``(B, ns)`` and previous frames ``(B, 3, S, S)`` in ``[-1, 1]`` (with floor
        maps, the cameras' world ``(x, z)`` ``(B, 2)``) -> the next frames, float32
        ``(B, 3, S, S)`` in ``[-1, 1]`` (fed back unrounded, as ``generate``)."""
        previous = previous.contiguous(memory_format=self._memory_format)
        with torch.inference_mode(), autocast(self.device, self.precision):
            frames = self._model(states, previous, camera)
        return frames.float()
