"""A deterministic LPIPS case shared by ``tests/test_lpips.py`` and
``benchmarks/check_lpips_reference.py``, which prints the ``lpips`` package's distances for it."""

from __future__ import annotations

import torch

from s2p_gym.evaluation.lpips import LPIPS


def deterministic_lpips(net: str) -> tuple[LPIPS, torch.Tensor, torch.Tensor]:
    """LPIPS with weights and two images from fixed formulas (no RNG, so any torch version
    gives the same ones), the images in [-1, 1]."""
    model = LPIPS(net)
    for index, tensor in enumerate(model.backbone.state_dict().values()):
        n = torch.arange(tensor.numel(), dtype=torch.float64)
        tensor.copy_((0.05 * torch.sin(0.37 * n + index)).view_as(tensor))
    for layer, weight in enumerate(model.lin):
        n = torch.arange(weight.numel(), dtype=torch.float64)
        weight.copy_((0.1 * torch.sin(n + layer).abs()).view_as(weight))
    grid = torch.arange(2 * 3 * 48 * 48, dtype=torch.float64).view(2, 3, 48, 48)
    x = torch.sin(0.01 * grid).float()
    y = torch.cos(0.013 * grid + 0.5).float()
    return model, x, y
