"""Choosing the torch device and the arithmetic precision: one rule for every command."""

from __future__ import annotations

import contextlib
import warnings
from typing import Literal, get_args

import torch

__all__ = [
    "PRECISIONS",
    "cpu_description",
    "TRAINING_PRECISIONS",
    "TrainingPrecision",
    "autocast",
    "resolve_device",
    "resolve_precision",
]

PRECISIONS = ("fp32", "bf16")
"""``fp32``: exact float32. ``bf16``: bfloat16 autocast (weights and losses stay float32)."""
TrainingPrecision = Literal["auto", "fp32", "bf16"]
"""A trainer's precision: one of :data:`PRECISIONS`, or ``auto`` (:func:`resolve_precision`)."""
TRAINING_PRECISIONS: tuple[str, ...] = get_args(TrainingPrecision)


def resolve_device(name: str | torch.device) -> torch.device:
    """``"auto"``: CUDA when available, else the CPU; ``"cpu"``, ``"cuda"`` (``"cuda:1"``...)
    as given.

    Raises:
        ValueError: for a CUDA device on a machine without one.
    """
    if isinstance(name, torch.device):
        return name
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={name!r} but no CUDA device is available; use 'auto' or 'cpu'.")
    return device


def bf16_is_fast(device: torch.device) -> bool:
    """Whether bfloat16 has hardware support on ``device``.

    CPUs: oneDNN's bf16 kernels need AVX-512 BF16 or AMX (Intel Sapphire Rapids and later, AMD
    Zen 4); elsewhere they are emulated and slower than float32. GPUs: Ampere and later.
    """
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported(including_emulation=False)
    if device.type == "cpu":
        # Not oneDNN's own check: it says yes for any AVX-512 CPU, where bf16 is emulated.
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    return False


def cpu_description() -> dict:
    """The CPU that timings were taken on: its model name (Linux; else the platform's) and
    whether bf16 runs natively on it, since both change every recorded rate."""
    import platform
    from pathlib import Path

    name = platform.processor() or "unknown"
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    return {"model": name, "bf16_is_fast": bf16_is_fast(torch.device("cpu"))}


def resolve_precision(name: str, device: torch.device) -> str:
    """``"auto"``: ``bf16`` where :func:`bf16_is_fast`, else ``fp32``; others as given, with a
    warning for ``bf16`` where it is emulated (tens of times slower than float32 on a CPU
    without AVX-512 BF16 or AMX)."""
    if name == "auto":
        return "bf16" if bf16_is_fast(device) else "fp32"
    if name not in PRECISIONS:
        raise ValueError(f"precision must be 'auto' or one of {PRECISIONS}, got {name!r}.")
    if name == "bf16" and not bf16_is_fast(device):
        warnings.warn(
            f"bf16 has no hardware support on this {device.type} and is emulated, slower than "
            "fp32; pass --precision auto (or fp32).",
            RuntimeWarning,
            stacklevel=2,
        )
    return name


def autocast(device: torch.device, precision: str):
    """The context that runs a forward pass at ``precision`` on ``device``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16)
