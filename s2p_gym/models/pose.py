"""Body maps from the state: where the generator should draw each body part (our extension).

The paper's generator learns where the limbs go from a 4x4 start map, a spatially uniform
modulation code and ``I_{t-1}``; on a CPU budget it draws them as smears. The geometry is not
unknown, though: the stored physics states give, through forward kinematics and the camera's
projection, the exact pixel capsule of every moving geom in every frame
(:mod:`s2p_gym.envs.body_geometry`). :class:`KeypointNet` learns ``state -> capsule end
points`` from them (a regression, minutes on a CPU) and :func:`capsule_maps` draws one channel
per geom; the generator is conditioned on those maps beside ``I_{t-1}``
(``GeneratorArchitecture.pose_maps``). At inference only the observed state is needed, so the
synthetic env and augmentation run unchanged.

Maths (docs/design.md, "Body maps"): for geom ``k`` with predicted ends ``a_k, b_k`` and radius
``r_k`` (normalised image coordinates), the map at pixel centre ``p`` is the area coverage of
the projected capsule, anti-aliased over one pixel ``h = 2 / S``::

    d_k(p) = | p - (a_k + clip(<p - a_k, b_k - a_k> / |b_k - a_k|^2, 0, 1) (b_k - a_k)) |
    M_k(p) = clip((r_k - d_k(p)) / h + 1/2, 0, 1)
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from s2p_gym.models.encoding import StateNormalizer

__all__ = ["KeypointNet", "capsule_maps"]

KEYPOINT_HIDDEN = 256
"""Width of the keypoint network's hidden layers."""
KEYPOINT_LAYERS = 3
"""Hidden layers of the keypoint network."""


def capsule_maps(ends: torch.Tensor, radius: torch.Tensor, size: int) -> torch.Tensor:
    """Coverage maps ``(B, K, size, size)`` in ``[0, 1]`` of ``K`` capsules with end points
    ``ends (B, K, 2, 2)`` (``(x, y)`` normalised to ``[-1, 1]``) and radii ``radius (K,)``."""
    if ends.ndim != 4 or ends.shape[-2:] != (2, 2):
        raise ValueError(f"Expected capsule ends of shape (B, K, 2, 2), got {tuple(ends.shape)}.")
    if radius.shape != ends.shape[1:2]:
        raise ValueError(
            f"Expected {ends.shape[1]} radii (one per capsule), got shape {tuple(radius.shape)}."
        )
    pixel = 2.0 / size
    centres = (torch.arange(size, device=ends.device, dtype=ends.dtype) + 0.5) * pixel - 1.0
    grid = torch.stack(torch.meshgrid(centres, centres, indexing="xy"), dim=-1)  # (S, S, 2) x, y
    start, stop = ends[:, :, 0, None, None, :], ends[:, :, 1, None, None, :]  # (B, K, 1, 1, 2)
    axis = stop - start
    length2 = (axis * axis).sum(-1).clamp_min(1e-12)
    along = (((grid - start) * axis).sum(-1) / length2).clamp(0.0, 1.0)
    distance = (grid - (start + along[..., None] * axis)).norm(dim=-1)
    return ((radius[None, :, None, None] - distance) / pixel + 0.5).clamp(0.0, 1.0)


class KeypointNet(nn.Module):
    """``state (B, ns) -> capsule ends (B, K, 2, 2)``: an MLP on the standardised state, with
    each geom's radius a fixed buffer (its median over the training frames: the cameras of the
    table keep every body at a nearly constant depth).

    Args:
        state_dim: size of the state.
        geoms: number ``K`` of capsules.
    """

    def __init__(self, state_dim: int, geoms: int) -> None:
        super().__init__()
        self.state_dim, self.geoms = int(state_dim), int(geoms)
        self.normalizer = StateNormalizer(self.state_dim)
        layers: list[nn.Module] = []
        width = self.state_dim
        for _ in range(KEYPOINT_LAYERS):
            layers += [nn.Linear(width, KEYPOINT_HIDDEN), nn.SiLU()]
            width = KEYPOINT_HIDDEN
        layers.append(nn.Linear(width, 4 * self.geoms))
        self.mlp = nn.Sequential(*layers)
        self.register_buffer("radius", torch.zeros(self.geoms))

    def set_radius(self, radius: np.ndarray) -> None:
        """Sets the capsules' radii (normalised image units), ``(K,)``."""
        radius = np.asarray(radius, dtype=np.float32)
        if radius.shape != (self.geoms,) or not np.all(np.isfinite(radius)) or radius.min() < 0:
            raise ValueError(f"Expected {self.geoms} finite radii >= 0, got {radius!r}.")
        self.radius.copy_(torch.from_numpy(radius))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """Raw states ``(B, ns)`` -> capsule ends ``(B, K, 2, 2)``, normalised coordinates."""
        ends = self.mlp(self.normalizer(state))
        return ends.view(len(state), self.geoms, 2, 2)

    def maps(self, state: torch.Tensor, size: int) -> torch.Tensor:
        """The :func:`capsule_maps` of the predicted capsules, ``(B, K, size, size)``."""
        return capsule_maps(self(state), self.radius.to(state.dtype), size)
