"""Floor maps: where each pixel's ray meets the checkered floor, for a camera that tracks the
body (our extension).

Under a tracking camera (cheetah's and walker's ``trackcom``) the floor's tiles scroll with
the body's x, which the observation omits: ``G(s_t, I_{t-1})`` cannot know where the tiles
are, so it blurs them. The camera's orientation and field of view are fixed, the floor is a
plane, so the tiles under every pixel follow from two numbers, the camera's world ``x`` and
height ``z`` (its ``y`` is constant in these planar tasks). :func:`floor_maps` turns them into
spatial maps the generator sees beside ``I_{t-1}`` (``GeneratorArchitecture.floor_maps``).
:class:`FloorCamera` holds the constants, read from the MuJoCo model when training starts
(:mod:`s2p_gym.envs.camera_geometry`) and stored in the generator's config, and tracks the
camera through an imagined rollout, where no physics state exists.

Maths (docs/design.md, "Floor maps"): a pixel at normalised ``(u, v)`` has the world ray
``d = R (u / f, -v / f, -1)`` (``R`` the camera's axes, ``f = 1 / tan(fovy / 2)``); it meets
the floor ``z = z_f`` at ``X = c + t d``, ``t = (z_f - c_z) / d_z > 0``. The maps are, for
harmonics ``k = 1, 2`` of the checker period ``P``, ``sin`` and ``cos`` of ``2 pi k X_x / P``
and of ``2 pi k X_y / P``, each faded out where one period spans fewer than
:data:`NYQUIST_PIXELS` pixels (there the rendered texture is a mipmapped average, and the
phase would alias), and the floor's coverage of the pixel (the ray inside the plane's
extent). Everything is masked off the floor.

Tracking: ``c_x = x_root + o(s)`` and ``c_z = h(s)``, with ``o`` and ``h`` least-squares
linear fits on the training states (the camera follows the subtree's centre of mass, whose
offset from the root depends on the pose); ``x_root`` is integrated from the root's x
velocity in the state with the trapezoid rule over the agent's time step.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from s2p_gym.checkpoint import config_from_dict

__all__ = ["FLOOR_CHANNELS", "FloorCamera", "floor_maps"]

HARMONICS = (1, 2)
"""Multiples of the checker's fundamental frequency in the maps: the first locates the tiles,
the second sharpens their edges."""
FLOOR_CHANNELS = 1 + 4 * len(HARMONICS)
"""Coverage, then ``sin x, cos x, sin y, cos y`` per harmonic."""
NYQUIST_PIXELS = 2.0
"""Pixels per period below which a harmonic's maps are 0 (faded in linearly up to twice)."""


@dataclass(kw_only=True)
class FloorCamera:
    """The constants of the floor maps and of the camera's tracking, JSON-serialisable.

    Geometry (from the MuJoCo model): ``rotation`` (9, row-major ``cam_xmat``: columns are the
    camera's axes in the world), ``fovy`` (degrees), ``camera_y`` (the camera's constant world
    y), ``floor_z``, ``floor_center`` and ``floor_half_size`` (x, y; the plane's extent, 0 for
    unbounded), ``period`` (world units of one checker repeat, two tiles).

    Tracking: ``root_position_index`` (the root x in a stored physics state, where an
    imagined rollout starts), ``root_velocity_index`` (its velocity in the state),
    ``agent_dt`` (seconds per agent step: control timestep times action repeat),
    ``offset_weights`` and
    ``height_weights`` (``state_dim + 1`` each, the last the intercept) of the fits
    ``c_x - x_root = [s, 1] w_o`` and ``c_z = [s, 1] w_h``.
    """

    rotation: list[float]
    fovy: float
    camera_y: float
    floor_z: float
    floor_center: list[float]
    floor_half_size: list[float]
    period: float
    root_position_index: int
    root_velocity_index: int
    agent_dt: float
    offset_weights: list[float]
    height_weights: list[float]

    def __post_init__(self) -> None:
        self.rotation = [float(v) for v in self.rotation]
        self.floor_center = [float(v) for v in self.floor_center]
        self.floor_half_size = [float(v) for v in self.floor_half_size]
        self.offset_weights = [float(v) for v in self.offset_weights]
        self.height_weights = [float(v) for v in self.height_weights]
        for name in ("fovy", "camera_y", "floor_z", "period", "agent_dt"):
            setattr(self, name, float(getattr(self, name)))
        self.root_velocity_index = int(self.root_velocity_index)
        self.root_position_index = int(self.root_position_index)
        if self.root_position_index < 0:
            raise ValueError(
                f"FloorCamera.root_position_index must be >= 0, got {self.root_position_index}."
            )
        values = [
            *self.rotation,
            *self.floor_center,
            *self.floor_half_size,
            *self.offset_weights,
            *self.height_weights,
            self.fovy,
            self.camera_y,
            self.floor_z,
            self.period,
            self.agent_dt,
        ]
        if not all(math.isfinite(v) for v in values):
            raise ValueError("FloorCamera holds NaN or inf; refit it from the dataset.")
        if len(self.rotation) != 9 or len(self.floor_center) != 2 or len(self.floor_half_size) != 2:
            raise ValueError(
                "FloorCamera.rotation needs 9 values, floor_center and floor_half_size 2 each."
            )
        if not (0 < self.fovy < 180 and self.period > 0 and self.agent_dt > 0):
            raise ValueError(
                f"FloorCamera needs 0 < fovy < 180, period > 0 and agent_dt > 0, got fovy "
                f"{self.fovy}, period {self.period}, agent_dt {self.agent_dt}."
            )
        state_dim = len(self.offset_weights) - 1
        if state_dim < 1 or len(self.height_weights) != state_dim + 1:
            raise ValueError(
                "FloorCamera.offset_weights and height_weights need state_dim + 1 values each, "
                f"got {len(self.offset_weights)} and {len(self.height_weights)}."
            )
        if not 0 <= self.root_velocity_index < state_dim:
            raise ValueError(
                f"FloorCamera.root_velocity_index must lie in [0, {state_dim}), got "
                f"{self.root_velocity_index}."
            )

    @property
    def state_dim(self) -> int:
        """Size of the states the tracking fits take."""
        return len(self.offset_weights) - 1

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for JSON)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FloorCamera:
        """Inverse of :meth:`to_dict`; unknown or missing keys are an error."""
        return config_from_dict(cls, data, "FloorCamera")

    # -- tracking through an imagined rollout -------------------------------------------------
    def root_x(self, physics_states: np.ndarray) -> np.ndarray:
        """The root's world x in stored physics states ``(B, P)``."""
        physics_states = np.asarray(physics_states, np.float64)
        if physics_states.ndim != 2 or physics_states.shape[1] <= self.root_position_index:
            raise ValueError(
                f"Expected physics states (B, P) with P > {self.root_position_index}, got "
                f"shape {physics_states.shape}."
            )
        return physics_states[:, self.root_position_index].copy()

    def _linear(self, weights: list[float], states: np.ndarray) -> np.ndarray:
        weights_array = np.asarray(weights, np.float64)
        return np.asarray(states, np.float64) @ weights_array[:-1] + weights_array[-1]

    def camera(self, states: np.ndarray, root_x: np.ndarray) -> np.ndarray:
        """``(B, 2)`` camera ``(x, z)`` of states ``(B, ns)`` whose root is at ``root_x (B,)``."""
        offset = self._linear(self.offset_weights, states)
        height = self._linear(self.height_weights, states)
        return np.stack([np.asarray(root_x, np.float64) + offset, height], axis=-1)

    def advance(
        self, root_x: np.ndarray, states: np.ndarray, next_states: np.ndarray
    ) -> np.ndarray:
        """The root x after one agent step from ``states`` to ``next_states`` (trapezoid rule
        on the root's x velocity)."""
        index = self.root_velocity_index
        velocity = 0.5 * (
            np.asarray(states, np.float64)[:, index] + np.asarray(next_states, np.float64)[:, index]
        )
        return np.asarray(root_x, np.float64) + self.agent_dt * velocity

    def track(self, states: np.ndarray, root_x0: float) -> np.ndarray:
        """``(T, 2)`` cameras of one trajectory of states ``(T, ns)`` whose first root x is
        ``root_x0``, integrated as an imagined rollout would."""
        states = np.asarray(states, np.float64)
        root_x = np.empty(len(states))
        root_x[0] = root_x0
        velocity = states[:, self.root_velocity_index]
        root_x[1:] = root_x0 + self.agent_dt * np.cumsum(0.5 * (velocity[1:] + velocity[:-1]))
        return self.camera(states, root_x)


def _rays(floor: FloorCamera, size: int, device, dtype) -> torch.Tensor:
    """World directions ``(S, S, 3)`` of the rays through the pixel centres."""
    focal = 1.0 / math.tan(math.radians(floor.fovy) / 2.0)
    pixel = 2.0 / size
    centres = (torch.arange(size, device=device, dtype=dtype) + 0.5) * pixel - 1.0
    v, u = torch.meshgrid(centres, centres, indexing="ij")  # rows, columns
    local = torch.stack([u / focal, -v / focal, -torch.ones_like(u)], dim=-1)
    rotation = torch.tensor(floor.rotation, device=device, dtype=dtype).view(3, 3)
    return local @ rotation.T


def _footprint(coordinate: torch.Tensor) -> torch.Tensor:
    """World units one pixel spans along ``coordinate (B, S, S)``: the larger of its steps
    to the next row and column (edges repeat the last step)."""
    rows = coordinate.diff(dim=1).abs()
    columns = coordinate.diff(dim=2).abs()
    rows = torch.cat([rows, rows[:, -1:]], dim=1)
    columns = torch.cat([columns, columns[:, :, -1:]], dim=2)
    return torch.maximum(rows, columns)


def floor_maps(floor: FloorCamera, camera: torch.Tensor, size: int) -> torch.Tensor:
    """The :data:`FLOOR_CHANNELS` floor maps ``(B, C, size, size)`` in ``[-1, 1]`` (coverage
    in ``[0, 1]``) of cameras at world ``(x, z)`` ``camera (B, 2)``."""
    if camera.ndim != 2 or camera.shape[1] != 2:
        raise ValueError(f"Expected cameras of shape (B, 2) (x, z), got {tuple(camera.shape)}.")
    # float64 in: a camera hundreds of metres down the floor keeps its sub-pixel phase.
    cam = camera.to(torch.float64)
    rays = _rays(floor, size, cam.device, torch.float64)
    down = rays[..., 2]
    height = floor.floor_z - cam[:, 1, None, None]  # (B, 1, 1), negative above the floor
    hits = (down < 0)[None] & (height < 0)
    t = torch.where(hits, height / torch.where(down < 0, down, -1.0)[None], 0.0)
    world_x = cam[:, 0, None, None] + t * rays[..., 0]
    world_y = floor.camera_y + t * rays[..., 1]
    coverage = hits.to(torch.float64)
    for coordinate, centre, half in zip(
        (world_x, world_y), floor.floor_center, floor.floor_half_size, strict=True
    ):
        if half > 0:  # a bounded plane: anti-aliased over one pixel's footprint at its edge
            inside = (half - (coordinate - centre).abs()) / _footprint(coordinate).clamp_min(1e-9)
            coverage = coverage * (inside + 0.5).clamp(0.0, 1.0)
    channels = [coverage]
    footprints = (_footprint(world_x), _footprint(world_y))
    for harmonic in HARMONICS:
        wavelength = floor.period / harmonic
        for coordinate, footprint in zip((world_x, world_y), footprints, strict=True):
            pixels_per_period = wavelength / footprint.clamp_min(1e-9)
            fade = ((pixels_per_period - NYQUIST_PIXELS) / NYQUIST_PIXELS).clamp(0.0, 1.0)
            phase = (2.0 * math.pi / wavelength) * coordinate
            weight = coverage * fade
            channels += [weight * torch.sin(phase), weight * torch.cos(phase)]
    return torch.stack(channels, dim=1).float()
