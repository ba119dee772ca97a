"""The S2P generator ``I_t = G(s_t, I_{t-1})`` (paper section 3.1, appendix A).

Pipeline: raw state -> :class:`StateNormalizer` -> positional encoding (21x the state size) ->
8-layer mapping network -> latent ``w``; a linear layer of ``w`` gives the first feature map,
which MAT residual blocks upsample (nearest) to the output size while halving the channels; the
previous image conditions every MAT (and, with ``image_encoder``, is also encoded by strided
convs and added to the first feature map); LeakyReLU, a 3x3 conv to RGB and ``tanh`` end it
(with ``output_blend``, a second conv's sigmoid mask mixes that RGB with I_{t-1}).

Spatial plan for ``image_size = S``: ``n = floor(log2(S / 4))`` blocks, the k-th from the end
producing ``ceil(S / 2^k)`` pixels, starting from ``ceil(S / 2^n)``: 64 -> 4, 8, 16, 32, 64;
84 -> 6, 11, 21, 42, 84; 128 -> 4, 8, ..., 128.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils import parametrize
from torch.nn.utils.parametrizations import spectral_norm as _spectral_norm

from s2p_gym.checkpoint import config_from_dict, load_tensors, save_tensors
from s2p_gym.models.blocks import ImageEncoder, MATResBlock
from s2p_gym.models.encoding import PositionalEncoding, StateNormalizer
from s2p_gym.models.floor import FLOOR_CHANNELS, FloorCamera, floor_maps
from s2p_gym.models.images import to_model_images, to_uint8_images
from s2p_gym.models.mapping import MappingNetwork
from s2p_gym.models.norm import resize_image
from s2p_gym.models.pose import KeypointNet

__all__ = [
    "FLOOR_FIELDS",
    "GENERATOR_FORMAT",
    "MODULATIONS",
    "GeneratorArchitecture",
    "GeneratorConfig",
    "Modulation",
    "S2PGenerator",
    "saved_config",
]

GENERATOR_FORMAT = "s2p-generator-v1"
_CHECKPOINT_NAME = "generator"
Modulation = Literal["mat", "sat"]
MODULATIONS: tuple[str, ...] = get_args(Modulation)
# Initial logit of the output_blend mask: sigmoid(-2) ~ 0.12, so a fresh model mostly copies
# I_{t-1} and learns where to paint instead of starting from a uniform grey image.
_BLEND_MASK_BIAS = -2.0
FLOOR_FIELDS = ("floor_maps", "floor_camera")
"""The config fields of the floor input, written only when ``floor_maps`` is on
(:meth:`GeneratorConfig.to_dict`)."""


@dataclass(kw_only=True)
class GeneratorArchitecture:
    """The generator's widths and options, whatever data it renders (paper section 3.1,
    appendix A); :class:`GeneratorConfig` adds the data's state size and image side.

    The defaults are the paper's architecture made narrower for CPUs (1.7M parameters at 64 px,
    see docs/design.md); each field names the paper-wide value.
    """

    w_dim: int = 128
    """Width of the latent w of the mapping network (paper-wide, as StyleGAN: 512)."""
    mapping_layers: int = 8
    """Layers of the mapping network (paper and StyleGAN: 8)."""
    mapping_lr_multiplier: float = 1.0
    """Learning-rate multiplier of the mapping's equalised layers (StyleGAN and the paper: 0.01).
    A fresh network computes the same function whatever the multiplier, which sets how fast Adam
    moves it: at 0.01 and lr 2e-4 the mapping's weights move ~2e-6 of their size per step, so a
    CPU budget of a few thousand steps leaves the mapping at its random initialisation."""
    pe_frequencies: int = 10
    """Frequencies 2^k pi, k = 0..L-1, of the positional encoding of the states (paper: 10)."""
    positional_encoding: bool = True
    """Positional encoding of the states (paper: on; off is its "no PE" ablation, the
    normalised state going straight to the mapping)."""
    mapping_input_norm: bool | None = None
    """StyleGAN's pixel norm on the mapping's input; unset follows ``positional_encoding``: on
    the encoding it keeps the state's magnitude (the sine blocks set a fixed scale), on a bare
    state it would erase it, handicapping the no-PE ablation."""
    modulation: Modulation = "mat"
    """``mat``: MAT, modulated by the state latent and the previous image (paper); ``sat``: by
    the state latent only (the paper's SAT ablation)."""
    base_channels: int = 16
    """Channels of the last residual block, doubling towards the first (paper-wide: 32)."""
    max_channels: int = 128
    """Cap on the channels of any feature map (paper-wide: 256)."""
    mat_hidden: int = 32
    """Hidden channels of each MAT's shared feature extractor (paper-wide: 64; SPADE: 128)."""
    spectral_norm: bool = True
    """Spectral normalisation on every generator conv (paper appendix A)."""
    image_encoder: bool = False
    """Also encode I_{t-1} by strided convs into the first feature map (:class:`ImageEncoder`):
    the paper's section 3.1 projects the previous image "at the first layer" as well as in
    every MAT."""
    output_blend: bool = False
    """Composite the output with I_{t-1} through a learned per-pixel mask,
    ``I_t = m * RGB + (1 - m) * I_{t-1}`` (``m`` the sigmoid of a second 3x3 conv head, started
    near copying: ``m ~ 0.12``), as video predictors do: what does not move is copied exactly
    instead of being re-synthesised, but a wrongly drawn limb that the mask copies is never
    erased. Not in the paper."""
    pose_maps: bool = False
    """Condition every MAT (and the image encoder) on one map per moving body part beside
    I_{t-1}: capsules drawn where a keypoint network, fitted to the dataset's physics states
    before training, places each geom for the state (:mod:`s2p_gym.models.pose`). It tells
    the generator where to draw the body instead of leaving it to learn that from a 4x4 map.
    Not in the paper (docs/design.md, "Body maps")."""
    floor_maps: bool = False
    """Condition every MAT (and the image encoder) on maps of where each pixel's ray meets the
    checkered floor (:mod:`s2p_gym.models.floor`), computed from the camera's world x and
    height: under a tracking camera the tiles scroll with the body's x, which the state
    omits. Only for tasks whose camera tracks the body; ``forward`` then takes the camera.
    Not in the paper (docs/design.md, "Floor maps")."""
    image_skips: bool = False
    """Add the image encoder's features to each block's output at the same resolution, as a
    U-Net's skip connections do, so the previous image and the body maps reach the output at
    full resolution instead of through the 4x4 start map only. Needs ``image_encoder``. Not in
    the paper."""

    def __post_init__(self) -> None:
        for name, minimum in {
            "w_dim": 1,
            "mapping_layers": 1,
            "pe_frequencies": 0,
            "base_channels": 1,
            "max_channels": 1,
            "mat_hidden": 1,
        }.items():
            _check_int(self, name, minimum)
        for name in (
            "positional_encoding",
            "spectral_norm",
            "image_encoder",
            "output_blend",
            "pose_maps",
            "floor_maps",
            "image_skips",
        ):
            _check_bool(self, name)
        if self.image_skips and not self.image_encoder:
            raise ValueError(
                f"{type(self).__name__}.image_skips adds the image encoder's features: pass "
                "image_encoder too (--image-encoder --image-skips)."
            )
        if self.mapping_input_norm is not None:
            _check_bool(self, "mapping_input_norm")
        multiplier = self.mapping_lr_multiplier
        if isinstance(multiplier, bool) or not isinstance(multiplier, (int, float, np.floating)):
            raise ValueError(
                f"{type(self).__name__}.mapping_lr_multiplier must be a number, got {multiplier!r}."
            )
        if not (math.isfinite(multiplier) and multiplier > 0):
            raise ValueError(
                f"{type(self).__name__}.mapping_lr_multiplier must be > 0, got {multiplier}."
            )
        self.mapping_lr_multiplier = float(multiplier)
        if self.modulation not in MODULATIONS:
            raise ValueError(
                f"{type(self).__name__}.modulation must be one of {MODULATIONS}, got "
                f"{self.modulation!r}."
            )
        if self.max_channels < self.base_channels:
            raise ValueError(
                f"{type(self).__name__}.max_channels ({self.max_channels}) must be >= "
                f"base_channels ({self.base_channels})."
            )


def _check_int(config: Any, name: str, minimum: int) -> None:
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{type(config).__name__}.{name} must be an int, got {value!r}.")
    if value < minimum:
        raise ValueError(f"{type(config).__name__}.{name} must be >= {minimum}, got {value}.")
    setattr(config, name, int(value))


def _check_bool(config: Any, name: str) -> None:
    value = getattr(config, name)
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{type(config).__name__}.{name} must be a bool, got {value!r}.")
    setattr(config, name, bool(value))


@dataclass(kw_only=True)
class GeneratorConfig(GeneratorArchitecture):
    """Everything that builds an :class:`S2PGenerator`: its architecture and the data's state
    size and image side; JSON-serialisable (flat) with :meth:`to_dict`."""

    state_dim: int
    """Size ``ns`` of the flattened state (cheetah 17, walker 24, ...)."""
    image_size: int = 64
    """Height = width of the generated images (the paper trains at 128)."""
    body_geoms: int = 0
    """Moving geoms of the task, one body map each (with ``pose_maps``; 0 without)."""
    floor_camera: dict[str, Any] | None = None
    """The camera and floor constants of the floor maps and of the camera's tracking
    (:meth:`FloorCamera.to_dict`, with ``floor_maps``; None without), so that a checkpoint
    draws its floor without the simulator."""

    def __post_init__(self) -> None:
        _check_int(self, "state_dim", 1)
        _check_int(self, "image_size", 8)
        _check_int(self, "body_geoms", 0)
        super().__post_init__()
        if self.pose_maps != (self.body_geoms > 0):
            raise ValueError(
                f"GeneratorConfig.pose_maps ({self.pose_maps}) needs body_geoms > 0, and "
                f"body_geoms ({self.body_geoms}) > 0 needs pose_maps."
            )
        if self.floor_maps != (self.floor_camera is not None):
            raise ValueError(
                f"GeneratorConfig.floor_maps ({self.floor_maps}) needs floor_camera, and "
                "floor_camera needs floor_maps."
            )
        if self.floor_camera is not None:
            floor = FloorCamera.from_dict(self.floor_camera)
            if floor.state_dim != self.state_dim:
                raise ValueError(
                    f"GeneratorConfig.floor_camera tracks states of size {floor.state_dim}, "
                    f"the generator takes {self.state_dim}."
                )
            self.floor_camera = floor.to_dict()
        if self.mapping_input_norm is None:
            self.mapping_input_norm = self.positional_encoding

    @classmethod
    def build(
        cls,
        architecture: GeneratorArchitecture,
        state_dim: int,
        image_size: int,
        body_geoms: int = 0,
        floor_camera: FloorCamera | None = None,
    ) -> GeneratorConfig:
        """The config of ``architecture`` for states of ``state_dim``, ``image_size`` px,
        (with ``pose_maps``) ``body_geoms`` moving geoms and (with ``floor_maps``) the
        ``floor_camera``."""
        fields = {f.name: getattr(architecture, f.name) for f in dataclasses.fields(architecture)}
        body_geoms = body_geoms if architecture.pose_maps else 0
        floor = floor_camera.to_dict() if architecture.floor_maps and floor_camera else None
        return cls(
            state_dim=state_dim,
            image_size=image_size,
            body_geoms=body_geoms,
            floor_camera=floor,
            **fields,
        )

    # -- derived layout -------------------------------------------------------------------------
    @property
    def num_blocks(self) -> int:
        """``floor(log2(image_size / 4))`` residual blocks."""
        # Integer arithmetic: the largest n with 4 * 2^n <= image_size.
        return (self.image_size // 4).bit_length() - 1

    @property
    def start_size(self) -> int:
        """Side of the first feature map: ``ceil(image_size / 2^num_blocks)``."""
        return math.ceil(self.image_size / 2**self.num_blocks)

    @property
    def block_sizes(self) -> list[int]:
        """Output side of each block: ``ceil(image_size / 2^k)`` for ``k = n-1 .. 0``."""
        return [math.ceil(self.image_size / 2**k) for k in range(self.num_blocks - 1, -1, -1)]

    @property
    def conditioning_channels(self) -> int:
        """Channels of what the MATs and the image encoder see: I_{t-1}, the body maps, then
        the floor maps."""
        return 3 + self.body_geoms + (FLOOR_CHANNELS if self.floor_maps else 0)

    @property
    def channels(self) -> list[int]:
        """Channels of the first feature map, then of each block's output."""
        n = self.num_blocks
        return [min(self.max_channels, self.base_channels * 2 ** (n - i)) for i in range(n + 1)]

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for JSON); without :data:`FLOOR_FIELDS` when ``floor_maps`` is off, so
        that a generator without floor maps writes the config it wrote before the option
        existed, and releases that predate it refuse a floor-map model instead of dropping
        its input."""
        data = dataclasses.asdict(self)
        if not self.floor_maps:
            for name in FLOOR_FIELDS:
                del data[name]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GeneratorConfig:
        """Inverse of :meth:`to_dict`: unknown or missing keys are an error, not silently
        dropped or defaulted (a default would be another model than the one trained), except
        :data:`FLOOR_FIELDS` missing together: that config has no floor input, the function
        their defaults build (the shipped zoo's generators are such configs)."""
        optional = set(FLOOR_FIELDS) if not set(FLOOR_FIELDS) & set(data) else set()
        hint = (
            "A generator.json without them was written by s2p-gym before 0.1.0, a layout "
            "this release does not read: train the generator again, or re-export a zoo entry "
            "with `s2p-gym zoo export`, with this release."
        )
        return config_from_dict(cls, data, f"{GENERATOR_FORMAT} config", optional, hint)


class S2PGenerator(nn.Module):
    """State-conditioned image generator ``I_t = G(s_t, I_{t-1})``.

    ``forward`` takes raw states (normalised inside with statistics set by
    :meth:`set_state_statistics`) and images in ``[-1, 1]``; :meth:`generate` rolls a whole
    trajectory out recurrently from uint8 images.
    """

    def __init__(self, config: GeneratorConfig) -> None:
        super().__init__()
        if not isinstance(config, GeneratorConfig):
            raise ValueError(f"Expected a GeneratorConfig, got {type(config).__name__}.")
        self.config = config
        self.normalizer = StateNormalizer(config.state_dim)
        if config.positional_encoding:
            self.encoding: PositionalEncoding | None = PositionalEncoding(config.pe_frequencies)
            mapping_in = self.encoding.output_dim(config.state_dim)
        else:
            self.encoding = None
            mapping_in = config.state_dim
        self.mapping = MappingNetwork(
            mapping_in,
            config.w_dim,
            config.mapping_layers,
            lr_multiplier=config.mapping_lr_multiplier,
            normalize_input=config.mapping_input_norm,
        )
        channels = config.channels
        # The first feature map is a linear function of w (SPADE's fc; no spectral norm there,
        # the paper's "all convolution layers" does not cover it).
        self.fc = nn.Linear(config.w_dim, channels[0] * config.start_size**2)
        self.image_encoder = (
            ImageEncoder(channels, config.conditioning_channels, spectral_norm=config.spectral_norm)
            if config.image_encoder
            else None
        )
        self.keypoints: KeypointNet | None = None
        if config.pose_maps:
            # Fitted before the generator trains (set_keypoints) and frozen: the body maps are
            # a function of the state, not something the image losses should bend.
            self.keypoints = KeypointNet(config.state_dim, config.body_geoms).requires_grad_(False)
        self.floor: FloorCamera | None = None
        if config.floor_camera is not None:
            self.floor = FloorCamera.from_dict(config.floor_camera)
        self.blocks = nn.ModuleList(
            MATResBlock(
                channels[i],
                channels[i + 1],
                config.w_dim,
                hidden_channels=config.mat_hidden,
                image_channels=config.conditioning_channels,
                use_image=config.modulation == "mat",
                spectral_norm=config.spectral_norm,
            )
            for i in range(config.num_blocks)
        )
        conv_img = nn.Conv2d(channels[-1], 3, 3, padding=1)
        self.conv_img = _spectral_norm(conv_img) if config.spectral_norm else conv_img
        self.conv_mask: nn.Module | None = None
        if config.output_blend:
            conv_mask = nn.Conv2d(channels[-1], 1, 3, padding=1)
            nn.init.constant_(conv_mask.bias, _BLEND_MASK_BIAS)
            self.conv_mask = _spectral_norm(conv_mask) if config.spectral_norm else conv_mask

    # -- properties and statistics --------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        """Device of the parameters."""
        return next(self.parameters()).device

    def parameter_count(self) -> int:
        """Number of trainable parameter values."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def set_state_statistics(self, mean: np.ndarray, std: np.ndarray) -> None:
        """Sets the dataset's state mean and std used to standardise raw states."""
        self.normalizer.set_statistics(mean, std)
        if self.keypoints is not None:
            self.keypoints.normalizer.set_statistics(mean, std)

    def set_keypoints(self, keypoints: KeypointNet) -> None:
        """Takes the weights of a fitted keypoint network (``pose_maps``), frozen."""
        if self.keypoints is None:
            raise ValueError("This generator has no body maps (pose_maps is off).")
        self.keypoints.load_state_dict(keypoints.state_dict())

    def conditioning(
        self, state: torch.Tensor, prev_image: torch.Tensor, camera: torch.Tensor | None = None
    ) -> torch.Tensor:
        """What the MATs and the image encoder see: ``I_{t-1}``, with ``pose_maps`` the body
        maps of ``state`` (in ``[-1, 1]`` like the image) and with ``floor_maps`` the floor
        maps of ``camera``, ``(B, conditioning_channels, S, S)``."""
        parts = [prev_image]
        if self.keypoints is not None:
            maps = self.keypoints.maps(state, self.config.image_size).to(prev_image.dtype)
            parts.append(2.0 * maps - 1.0)
        if self.floor is not None:
            floor = floor_maps(self.floor, camera, self.config.image_size)
            parts.append(floor.to(prev_image.dtype))
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)

    # -- model ----------------------------------------------------------------------------------
    def _check_inputs(
        self, state: torch.Tensor, prev_image: torch.Tensor, camera: torch.Tensor | None
    ) -> None:
        size, state_dim = self.config.image_size, self.config.state_dim
        if self.floor is not None and (
            camera is None or camera.ndim != 2 or tuple(camera.shape) != (len(state), 2)
        ):
            got = None if camera is None else tuple(camera.shape)
            raise ValueError(
                "This generator draws the floor from the camera: pass camera (B, 2), the "
                f"camera's world (x, z) (FloorCamera), got {got}."
            )
        if self.floor is None and camera is not None:
            raise ValueError("This generator has no floor maps; pass no camera.")
        if state.ndim != 2 or state.shape[1] != state_dim:
            raise ValueError(
                f"Expected states of shape (B, {state_dim}), got {tuple(state.shape)}."
            )
        if prev_image.ndim != 4 or tuple(prev_image.shape[1:]) != (3, size, size):
            raise ValueError(
                f"Expected previous images of shape (B, 3, {size}, {size}), got "
                f"{tuple(prev_image.shape)}."
            )
        if state.shape[0] != prev_image.shape[0]:
            raise ValueError(
                f"Batch sizes differ: {state.shape[0]} states, {prev_image.shape[0]} images."
            )

    def latent(self, state: torch.Tensor) -> torch.Tensor:
        """Raw states ``(B, state_dim)`` -> latent ``w`` ``(B, w_dim)``."""
        x = self.normalizer(state)
        if self.encoding is not None:
            x = self.encoding(x)
        return self.mapping(x)

    def forward(
        self, state: torch.Tensor, prev_image: torch.Tensor, camera: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Raw states ``(B, state_dim)`` and previous images ``(B, 3, S, S)`` in ``[-1, 1]``
        (with ``floor_maps``, the cameras' world ``(x, z)`` ``(B, 2)`` too) -> images
        ``(B, 3, S, S)`` in ``[-1, 1]``."""
        self._check_inputs(state, prev_image, camera)
        config = self.config
        prev_image = prev_image.to(self.fc.weight.dtype)
        state = state.to(self.fc.weight.dtype)
        w = self.latent(state)
        condition = self.conditioning(state, prev_image, camera)
        x = self.fc(w).view(-1, config.channels[0], config.start_size, config.start_size)
        skips: list[torch.Tensor] = []
        if self.image_encoder is not None:
            features = self.image_encoder.features(condition)  # full resolution first
            x = x + features[-1]
            # Block i outputs the resolution and channels of feature n - 1 - i.
            skips = features[-2::-1] if config.image_skips else []
        for index, (block, size) in enumerate(zip(self.blocks, config.block_sizes, strict=True)):
            x = F.interpolate(x, size=(size, size), mode="nearest")
            # Resized once per block, shared by the block's two or three MATs.
            image = resize_image(condition, (size, size)) if config.modulation == "mat" else None
            x = block(x, w, image)
            if skips:
                x = x + skips[index]
        x = F.leaky_relu(x, 0.2)
        rgb = torch.tanh(self.conv_img(x))
        if self.conv_mask is None:
            return rgb
        mask = torch.sigmoid(self.conv_mask(x))
        # A convex combination of two images in [-1, 1] stays in [-1, 1].
        return mask * rgb + (1.0 - mask) * prev_image.to(rgb.dtype)

    # -- recurrent generation -------------------------------------------------------------------
    def _validate_generate(
        self, states: np.ndarray, first_image: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        size, state_dim = self.config.image_size, self.config.state_dim
        if not isinstance(states, np.ndarray):
            raise ValueError(f"states must be a numpy array, got {type(states).__name__}.")
        if not isinstance(first_image, np.ndarray):
            raise ValueError(
                f"first_image must be a numpy array, got {type(first_image).__name__}."
            )
        if not (
            np.issubdtype(states.dtype, np.floating) or np.issubdtype(states.dtype, np.integer)
        ):
            raise ValueError(f"states must be real numbers, got dtype {states.dtype}.")
        if states.ndim not in (2, 3) or states.shape[-1] != state_dim:
            raise ValueError(
                f"Expected states of shape (T, {state_dim}) or (B, T, {state_dim}), got "
                f"{states.shape}."
            )
        batched = states.ndim == 3
        expected = (states.shape[0], size, size, 3) if batched else (size, size, 3)
        if first_image.shape != expected:
            raise ValueError(
                f"Expected first_image of shape {expected} (uint8 HWC) for states of shape "
                f"{states.shape}, got {first_image.shape}."
            )
        if first_image.dtype != np.uint8:
            raise ValueError(f"first_image must be uint8, got dtype {first_image.dtype}.")
        states32 = states.astype(np.float32)
        if not np.isfinite(states32).all():
            raise ValueError("states contain NaN or inf (or values beyond float32's range).")
        if not batched:
            return states32[None], first_image[None], False
        return states32, first_image, True

    def _validate_cameras(
        self, cameras: np.ndarray | None, shape: tuple[int, int], batched: bool
    ) -> np.ndarray | None:
        if self.floor is None:
            if cameras is not None:
                raise ValueError("This generator has no floor maps; pass no cameras.")
            return None
        expected = (*shape, 2) if batched else (shape[1], 2)
        if cameras is None or np.shape(cameras) != expected:
            got = None if cameras is None else np.shape(cameras)
            raise ValueError(
                f"This generator draws the floor from the camera: pass cameras of shape "
                f"{expected} (the camera's world x, z at each state), got {got}."
            )
        cameras64 = np.asarray(cameras, np.float64)
        if not np.isfinite(cameras64).all():
            raise ValueError("cameras contain NaN or inf.")
        return cameras64 if batched else cameras64[None]

    def generate(
        self,
        states: np.ndarray,
        first_image: np.ndarray,
        zero_image: bool = False,
        batch_size: int = 256,
        cameras: np.ndarray | None = None,
    ) -> np.ndarray:
        """Recurrently renders trajectories: frame ``t`` is ``G(s_t, frame_{t-1})``.

        Args:
            states: raw states ``(T, ns)``, or ``(B, T, ns)`` for ``B`` trajectories.
            first_image: uint8 ``(S, S, 3)`` (or ``(B, S, S, 3)``): frame ``-1``, the image the
                first state is conditioned on.
            zero_image: ablation "zero image input at inference": every step is conditioned on a
                black image (all-zero uint8 pixels, ``-1`` in model space) instead.
            batch_size: trajectories generated in parallel.
            cameras: with ``floor_maps``, the camera's world ``(x, z)`` at each state,
                ``(T, 2)`` (or ``(B, T, 2)``); without, None.

        Returns:
            uint8 ``(T, S, S, 3)`` or ``(B, T, S, S, 3)``.

        Each step feeds the *float* output of the previous step (not its uint8 rounding) to the
        next: quantising in the loop would add rounding noise the model never needs to see, and
        the float output is what a differentiable multi-step rollout would use too.
        """
        if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)):
            raise ValueError(f"batch_size must be an int, got {batch_size!r}.")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}.")
        states32, first, batched = self._validate_generate(states, first_image)
        num, horizon = states32.shape[:2]
        cameras64 = self._validate_cameras(cameras, states32.shape[:2], batched)
        size = self.config.image_size
        frames = np.empty((num, horizon, size, size, 3), dtype=np.uint8)
        device, was_training = self.device, self.training
        self.eval()
        try:
            # The spectral-normalised weights are computed once for the call, not every frame.
            with torch.inference_mode(), parametrize.cached():
                for start in range(0, num, batch_size):
                    stop = min(start + batch_size, num)
                    chunk = torch.from_numpy(states32[start:stop]).to(device)
                    prev = to_model_images(first[start:stop]).to(device)
                    black = torch.full_like(prev, -1.0)
                    camera = None
                    if cameras64 is not None:
                        camera = torch.from_numpy(cameras64[start:stop]).to(device)
                    for t in range(horizon):
                        step_camera = None if camera is None else camera[:, t]
                        frame = self(chunk[:, t], black if zero_image else prev, step_camera)
                        frames[start:stop, t] = to_uint8_images(frame)
                        prev = frame
        finally:
            self.train(was_training)
        return frames if batched else frames[0]

    # -- checkpoints ----------------------------------------------------------------------------
    def save(self, directory: str | os.PathLike) -> Path:
        """Writes ``generator.safetensors`` (weights, spectral-norm vectors, state statistics)
        and ``generator.json`` (format tag and config) into ``directory``."""
        meta = {"format": GENERATOR_FORMAT, "config": self.config.to_dict()}
        return save_tensors(directory, _CHECKPOINT_NAME, self.state_dict(), meta)

    @classmethod
    def load(cls, directory: str | os.PathLike, device: str | torch.device = "cpu") -> S2PGenerator:
        """Rebuilds a generator saved by :meth:`save`, on ``device``, in eval mode."""
        tensors, meta = load_tensors(directory, _CHECKPOINT_NAME)
        model = cls(_config_of(directory, meta))
        model.load_state_dict(tensors, strict=True)
        return model.to(device).eval()


def _config_of(directory: str | os.PathLike, meta: dict[str, Any]) -> GeneratorConfig:
    if meta.get("format") != GENERATOR_FORMAT:
        raise ValueError(
            f"{Path(directory) / (_CHECKPOINT_NAME + '.json')} has format "
            f"{meta.get('format')!r}, expected {GENERATOR_FORMAT!r}."
        )
    return GeneratorConfig.from_dict(meta["config"])


def saved_config(directory: str | os.PathLike) -> GeneratorConfig:
    """The config of the generator :meth:`S2PGenerator.save` wrote into ``directory``, from
    its ``generator.json`` alone: what a caller must know before it loads the start data,
    such as whether the floor maps need the data's physics states."""
    path = Path(directory) / f"{_CHECKPOINT_NAME}.json"
    if not path.is_file():
        raise FileNotFoundError(f"Checkpoint file {path} is missing.")
    return _config_of(directory, json.loads(path.read_text()))
