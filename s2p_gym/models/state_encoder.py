"""A state encoder: a small convolutional net that reads a frame stack and predicts the state.

The second representation of the offline-RL protocol, beside the SLAC-style latent model of
:mod:`s2p_gym.models.latent` (docs/results/offline-rl.md, the ladder's pixel rungs). S2P's
datasets carry the simulator's state next to every frame, and the paper's generator already
conditions on it (section 3), so regressing the state from the last ``frame_stack`` frames
stays inside the paper's assumptions: the learner then trains on a state-sized feature of
the pixels, encoded once per dataset, at the cost of a state learner. Whatever the encoder
gets wrong about a frame (an imagined frame's artefacts included) reaches the learner, which
is what the pixel rungs measure.

The prediction is of the *standardised* state (the training data's mean and std, kept in the
model), so every component counts alike in the loss and the feature is on one scale. With
``periodic_angles``, each unbounded hinge angle of the task (``TaskSpec.unbounded_angles``)
is predicted as its sine in the angle's place and its cosine after the state: a frame shows
such an angle only modulo a full turn, so the winding angle itself cannot be read from it.
Frames are ``uint8`` stacks ``(B, 3 * frame_stack, S, S)``, oldest first, as the loader stacks
them.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from s2p_gym.checkpoint import config_from_dict, load_tensors, save_tensors
from s2p_gym.models.encoding import constant_safe_std

__all__ = [
    "STATE_ENCODER_FORMAT",
    "STATE_ENCODER_NAME",
    "StateEncoder",
    "StateEncoderArchitecture",
    "StateEncoderConfig",
]

STATE_ENCODER_FORMAT = "s2p-state-encoder-v1"
STATE_ENCODER_NAME = "state_encoder"
"""The model's files in a run folder: ``state_encoder.safetensors`` and ``.json``."""
_SMALLEST_MAP = 4  # the convolutions halve the frame down to a 4x4 map


@dataclass
class StateEncoderArchitecture:
    """The encoder's shape, chosen by the user (the data gives the rest)."""

    frame_stack: int = 3
    """Frames per stack: three give velocities as differences (DrQ's and SLAC's choice)."""
    channels: int = 32
    """Channels of the first convolution; each stride-2 convolution after it doubles them
    (at most 4x: the linear layer after the 4x4 map holds most of the weights)."""
    hidden: int = 256
    """Width of the hidden layer between the convolutions and the state."""
    periodic_angles: bool = False
    """Predict the sine and cosine of the task's unbounded hinge angles (reacher's shoulder,
    cheetah's pitch) instead of the angle, which a frame shows only modulo a full turn; the
    feature grows by one entry per such angle."""

    def __post_init__(self) -> None:
        for name in ("frame_stack", "channels", "hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}.")


@dataclass
class StateEncoderConfig(StateEncoderArchitecture):
    """The architecture plus what the data fixes: the frame side and the state size."""

    image_size: int = 64
    """Side of the square frames."""
    state_dim: int = 1
    """Size of the state vector predicted (the feature the learners read)."""
    angle_components: tuple[int, ...] = ()
    """The state's unbounded hinge angles, predicted as sine and cosine (the task's
    ``unbounded_angles`` with ``periodic_angles``, else none)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        size = self.image_size
        if size < 2 * _SMALLEST_MAP or size & (size - 1):
            raise ValueError(
                f"image_size must be a power of two >= {2 * _SMALLEST_MAP}, got {size}."
            )
        if self.state_dim < 1:
            raise ValueError(f"state_dim must be >= 1, got {self.state_dim}.")
        self.angle_components = tuple(int(index) for index in self.angle_components)
        outside = [i for i in self.angle_components if not 0 <= i < self.state_dim]
        if outside or len(set(self.angle_components)) != len(self.angle_components):
            raise ValueError(
                f"angle_components must be distinct places in a state of {self.state_dim}, "
                f"got {list(self.angle_components)}."
            )

    @classmethod
    def build(
        cls,
        architecture: StateEncoderArchitecture,
        image_size: int,
        state_dim: int,
        unbounded_angles: tuple[int, ...] = (),
    ) -> StateEncoderConfig:
        """The config for frames of ``image_size`` and states of ``state_dim`` whose task has
        ``unbounded_angles`` (used with ``periodic_angles`` only)."""
        angles = tuple(unbounded_angles) if architecture.periodic_angles else ()
        return cls(
            **dataclasses.asdict(architecture),
            image_size=image_size,
            state_dim=state_dim,
            angle_components=angles,
        )

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["angle_components"] = list(self.angle_components)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StateEncoderConfig:
        # Encoders saved before the periodic angles predicted every angle as it is.
        return config_from_dict(
            cls, data, "state encoder config", optional=("periodic_angles", "angle_components")
        )

    @property
    def latent_dim(self) -> int:
        """Size of the feature the learners read (the state's, plus a cosine per periodic
        angle), named as the latent model's."""
        return self.state_dim + len(self.angle_components)


class StateEncoder(nn.Module):
    """Frame stack -> standardised state (:meth:`targets`). ``forward`` takes float images in
    ``[-1, 1]``; :meth:`encode` takes the loader's ``uint8`` stacks."""

    def __init__(self, config: StateEncoderConfig) -> None:
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        channels_in, channels, size = 3 * config.frame_stack, config.channels, config.image_size
        while size > _SMALLEST_MAP:
            layers += [nn.Conv2d(channels_in, channels, 3, stride=2, padding=1), nn.ReLU()]
            channels_in, size = channels, size // 2
            channels = min(2 * channels, 4 * config.channels)
        self.convolutions = nn.Sequential(*layers)
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(channels_in * _SMALLEST_MAP**2, config.hidden),
            nn.LayerNorm(config.hidden),
            nn.ReLU(),
            nn.Linear(config.hidden, config.latent_dim),
        )
        self.register_buffer("state_mean", torch.zeros(config.state_dim))
        self.register_buffer("state_std", torch.ones(config.state_dim))

    def set_statistics(self, states: np.ndarray) -> None:
        """Standardises predictions by the training states' mean and std (a component that
        never moved is centred, not scaled)."""
        states = np.asarray(states, np.float64)
        with torch.no_grad():
            self.state_mean.copy_(torch.as_tensor(states.mean(0), dtype=torch.float32))
            std = constant_safe_std(states.std(0))
            self.state_std.copy_(torch.as_tensor(std, dtype=torch.float32))

    def targets(self, states: torch.Tensor) -> torch.Tensor:
        """``(B, state_dim)`` states -> ``(B, latent_dim)``: what the encoder predicts for
        them (standardised, each periodic angle as its sine, its cosine appended)."""
        standard = (states - self.state_mean) / self.state_std
        angles = list(self.config.angle_components)
        if not angles:
            return standard
        raw = states[:, angles]
        standard[:, angles] = torch.sin(raw)  # a fresh tensor: the inputs stay as they are
        return torch.cat([standard, torch.cos(raw)], 1)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``(B, 3k, S, S)`` float in ``[-1, 1]`` -> ``(B, latent_dim)`` predicted targets."""
        return self.head(self.convolutions(images))

    def encode(self, stacks: torch.Tensor | np.ndarray) -> torch.Tensor:
        """``(B, 3k, S, S)`` uint8 stacks (the loader's) -> ``(B, latent_dim)`` features."""
        stacks = torch.as_tensor(np.asarray(stacks) if isinstance(stacks, np.ndarray) else stacks)
        expected = (3 * self.config.frame_stack, self.config.image_size, self.config.image_size)
        if stacks.dtype != torch.uint8 or tuple(stacks.shape[1:]) != expected:
            raise ValueError(
                f"Expected uint8 frame stacks of shape (B, {', '.join(map(str, expected))}), "
                f"got {stacks.dtype} {tuple(stacks.shape)}."
            )
        images = stacks.to(self.state_mean.device).float() / 127.5 - 1.0
        return self(images)

    def save(self, directory: str | os.PathLike, half: bool = False) -> Path:
        """Writes ``state_encoder.safetensors`` and ``state_encoder.json`` into ``directory``;
        ``half``: the weights in float16, the size to ship in a repository (:meth:`load`
        reads them back into float32: that rounded model is then the one every user runs)."""
        tensors = self.state_dict()
        if half:
            tensors = {name: tensor.half() for name, tensor in tensors.items()}
        meta = {"format": STATE_ENCODER_FORMAT, "config": self.config.to_dict()}
        return save_tensors(directory, STATE_ENCODER_NAME, tensors, meta)

    @classmethod
    def load(cls, directory: str | os.PathLike, device: str | torch.device = "cpu") -> StateEncoder:
        """Rebuilds an encoder saved by :meth:`save`, on ``device``, in eval mode."""
        tensors, meta = load_tensors(directory, STATE_ENCODER_NAME)
        if meta.get("format") != STATE_ENCODER_FORMAT:
            raise ValueError(
                f"{Path(directory) / (STATE_ENCODER_NAME + '.json')} has format "
                f"{meta.get('format')!r}, expected {STATE_ENCODER_FORMAT!r}."
            )
        model = cls(StateEncoderConfig.from_dict(meta["config"]))
        model.load_state_dict(tensors, strict=True)
        return model.to(device).eval()
