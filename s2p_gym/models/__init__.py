"""S2P's generative models: the state-conditioned generator, its discriminators and losses.

Split by role as SPADE's ``models/networks``: image conversions (:mod:`.images`), state encoding
(:mod:`.encoding`), the latent mapping (:mod:`.mapping`), MAT (:mod:`.norm`), residual blocks
(:mod:`.blocks`), the generator (:mod:`.generator`), discriminators (:mod:`.discriminator`),
losses (:mod:`.losses`) and the pretrained ImageNet conv stacks they and LPIPS load
(:mod:`.backbones`).
"""

from __future__ import annotations

from s2p_gym.models.blocks import ImageEncoder, MATResBlock
from s2p_gym.models.discriminator import MultiScaleDiscriminator, PatchDiscriminator
from s2p_gym.models.encoding import PositionalEncoding, StateNormalizer
from s2p_gym.models.generator import (
    GENERATOR_FORMAT,
    GeneratorArchitecture,
    GeneratorConfig,
    S2PGenerator,
)
from s2p_gym.models.images import to_model_images, to_uint8_images
from s2p_gym.models.losses import (
    PerceptualLoss,
    VGG19Features,
    feature_matching_loss,
    find_vgg19_weights,
    hinge_d_loss,
    hinge_g_loss,
)
from s2p_gym.models.mapping import EqualizedLinear, MappingNetwork, PixelNorm
from s2p_gym.models.norm import MAT

__all__ = [
    "GENERATOR_FORMAT",
    "EqualizedLinear",
    "GeneratorArchitecture",
    "GeneratorConfig",
    "ImageEncoder",
    "MAT",
    "MATResBlock",
    "MappingNetwork",
    "MultiScaleDiscriminator",
    "PatchDiscriminator",
    "PerceptualLoss",
    "PixelNorm",
    "PositionalEncoding",
    "S2PGenerator",
    "StateNormalizer",
    "VGG19Features",
    "feature_matching_loss",
    "find_vgg19_weights",
    "hinge_d_loss",
    "hinge_g_loss",
    "to_model_images",
    "to_uint8_images",
]
