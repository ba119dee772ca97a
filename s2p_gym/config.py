"""The conventions of every command's typed config, from which the CLI is derived (tyro).

- One dataclass per concept, with a docstring under each field: the flag's help text.
- Optional values are ``X | None = None``, choices ``Literal[...]``, lists ``tuple[T, ...]``.
- A config that belongs to another is a field of it. ``Inline[RunConfig]`` puts its flags at
  the parent's level (``--out``, ``--resume``); a plain field prefixes them with its name
  (``--iql.expectile``), for configs whose names would otherwise clash.
- ``Positional[str]`` is a positional argument (a dataset name) instead of a flag;
  ``Annotated[Positional[str], shown_as("DATASET")]`` names it in the usage line.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated, Literal, TypeVar, get_args

import tyro

__all__ = ["PRECISION_CHOICES", "ComputeConfig", "Inline", "Positional", "Precision", "shown_as"]

_Config = TypeVar("_Config")

Inline = Annotated[_Config, tyro.conf.arg(name="")]
"""A nested config whose flags appear without its field name as prefix."""

Positional = tyro.conf.Positional
"""A field given as a positional argument on the command line."""


def shown_as(metavar: str):
    """Annotation naming a field's value in ``--help`` (``DATASET`` instead of ``STR``)."""
    return tyro.conf.arg(metavar=metavar)


Precision = Literal["auto", "fp32", "bf16"]
"""Arithmetic of a command's forward passes (see :class:`ComputeConfig`)."""
PRECISION_CHOICES: tuple[str, ...] = get_args(Precision)
_DEVICE_PATTERN = re.compile(r"auto|cpu|cuda(:\d+)?")


@dataclass
class ComputeConfig:
    """What a command computes on: the same flags and defaults for every command
    (resolved by :func:`s2p_gym.devices.resolve_compute`)."""

    device: str = "auto"
    """``auto``: this process's GPU (under torchrun, its local rank's) when there is one per
    rank, else the CPU, with a message; ``cpu``; ``cuda`` (under torchrun, the local rank's
    GPU) or ``cuda:N``, which fail when that GPU cannot be had."""
    threads: int | None = None
    """Torch CPU threads; unset leaves torch's default (one per core)."""
    precision: Precision = "auto"
    """``fp32``: float32 throughout, TF32 off for matmuls and cuDNN convolutions; ``bf16``:
    bfloat16 autocast of the generator's and the latent model's forward passes (weights,
    optimiser state and losses stay float32; the dynamics ensemble, SAC and the offline
    learners stay fp32), with a warning where the device emulates it; ``auto``: bf16 where
    the device has it in hardware (Ampere GPUs and later, CPUs with AVX-512 BF16 or AMX),
    else fp32. The run's summary records what ran."""

    def __post_init__(self) -> None:
        if not _DEVICE_PATTERN.fullmatch(str(self.device)):
            raise ValueError(
                f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {self.device!r}."
            )
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1 (or unset), got {self.threads}.")
        if self.precision not in PRECISION_CHOICES:
            raise ValueError(
                f"precision must be one of {PRECISION_CHOICES}, got {self.precision!r}."
            )
