"""Choosing the torch device and the arithmetic precision: one rule for every command.

Every command resolves its :class:`~s2p_gym.config.ComputeConfig` once
(:func:`resolve_compute`): the device (:func:`resolve_device`), torch's CPU threads and the
precision, whose float32 matmul and convolution settings are set for the whole process
(:func:`apply_precision`), so that ``fp32`` means float32 on a GPU as on a CPU.
"""

from __future__ import annotations

import contextlib
import os
import sys
import warnings
from dataclasses import dataclass

import torch

from s2p_gym.config import PRECISION_CHOICES, ComputeConfig

__all__ = [
    "PRECISIONS",
    "TRAINING_PRECISIONS",
    "Compute",
    "apply_precision",
    "autocast",
    "bf16_is_fast",
    "cpu_description",
    "local_ranks",
    "resolve_compute",
    "resolve_device",
    "resolve_precision",
]

PRECISIONS = ("fp32", "bf16")
"""``fp32``: float32, TF32 off for matmuls and cuDNN convolutions. ``bf16``: bfloat16
autocast of the forward passes (weights and losses stay float32; outside autocast, as fp32)."""
TRAINING_PRECISIONS: tuple[str, ...] = PRECISION_CHOICES
"""A command's precision: one of :data:`PRECISIONS`, or ``auto`` (:func:`resolve_precision`)."""

_announced: set[str] = set()
"""Messages already printed by this process (each once)."""


def local_ranks() -> tuple[int, int]:
    """This process's rank on its machine and the number of ranks there (torchrun's
    ``LOCAL_RANK`` and ``LOCAL_WORLD_SIZE``; ``(0, 1)`` without torchrun)."""
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    ranks_here = int(os.environ.get("LOCAL_WORLD_SIZE", os.environ.get("WORLD_SIZE", "1")))
    return local_rank, max(ranks_here, local_rank + 1)


def _announce(message: str) -> None:
    """Prints ``message`` to stderr once per process (rank 0 alone under torchrun)."""
    if message in _announced or os.environ.get("RANK", "0") != "0":
        return
    _announced.add(message)
    print(f"s2p-gym: {message}", file=sys.stderr, flush=True)


def resolve_device(name: str | torch.device) -> torch.device:
    """The device a command named ``name`` runs on.

    ``auto``: ``cuda:<local rank>`` when this machine has a CUDA device for each of its ranks
    (one process: ``cuda:0``), else the CPU, with a message saying why. ``cuda``: the same GPU,
    or an error. ``cuda:N``: that GPU (under torchrun only the local rank's). ``cpu``: the CPU.
    A ``torch.device`` is taken as given.

    Raises:
        ValueError: CUDA was asked for and this process cannot have a GPU of its own.
    """
    if isinstance(name, torch.device):
        return name
    local_rank, ranks_here = local_ranks()
    gpus = torch.cuda.device_count() if torch.cuda.is_available() else 0
    shortfall = None
    if gpus == 0:
        shortfall = "no CUDA device is available"
    elif gpus < ranks_here:
        shortfall = (
            f"{ranks_here} ranks on this machine share {gpus} CUDA device(s) (one each is "
            f"needed; run at most {gpus} per machine: torchrun --nproc_per_node {gpus})"
        )
    if name == "auto":
        if shortfall is None:
            return torch.device("cuda", local_rank)
        _announce(f"device 'auto' runs on the CPU: {shortfall}.")
        return torch.device("cpu")
    try:
        device = torch.device(name)
    except RuntimeError as error:
        raise ValueError(
            f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {name!r}."
        ) from error
    if device.type != "cuda":
        return device
    if shortfall is not None:
        raise ValueError(f"device={name!r} but {shortfall}; use --device auto or cpu.")
    if device.index is None:
        return torch.device("cuda", local_rank)
    if ranks_here > 1 and device.index != local_rank:
        raise ValueError(
            f"device={name!r} under torchrun: each rank takes the GPU of its local rank; pass "
            "--device cuda."
        )
    if device.index >= gpus:
        raise ValueError(f"device={name!r} but this machine has {gpus} CUDA device(s).")
    return device


def bf16_is_fast(device: torch.device) -> bool:
    """Whether bfloat16 has hardware support on ``device``.

    CPUs: oneDNN's bf16 kernels need AVX-512 BF16 or AMX (Intel Sapphire Rapids and later, AMD
    Zen 4); elsewhere they are emulated and slower than float32. GPUs: Ampere (compute
    capability 8.0) and later.
    """
    if device.type == "cuda":
        return torch.cuda.get_device_capability(device) >= (8, 0)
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


def apply_precision(precision: str) -> dict:
    """Sets this process's float32 arithmetic for ``precision`` and returns what it is.

    Both modes turn TF32 off, for matmuls (``torch.backends.cuda.matmul``, and the float32
    matmul precision ``highest``) and for cuDNN convolutions, which default to TF32 on
    Ampere GPUs: float32 work is float32 on every device, and ``bf16`` is bfloat16 exactly
    where :func:`autocast` says so.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    torch.set_float32_matmul_precision("highest")
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    return {
        "precision": precision,
        "autocast": "bfloat16" if precision == "bf16" else None,
        "tf32_matmul": torch.backends.cuda.matmul.allow_tf32,
        "tf32_conv": torch.backends.cudnn.allow_tf32,
    }


@dataclass(frozen=True)
class Compute:
    """A resolved :class:`~s2p_gym.config.ComputeConfig`: what a command runs on."""

    device: torch.device
    precision: str
    """``fp32`` or ``bf16`` (``auto`` resolved for ``device``)."""
    threads: int
    """Torch's CPU threads."""

    def describe(self) -> dict:
        """The figures a run's summary records: device (and GPU name), precision and what it
        sets, threads, and whether bf16 is native on the device."""
        described = {
            "device": str(self.device),
            "threads": self.threads,
            "bf16_is_fast": bf16_is_fast(self.device),
            **apply_precision(self.precision),
        }
        if self.device.type == "cuda":
            described["gpu"] = torch.cuda.get_device_name(self.device)
        return described


def resolve_compute(
    config: ComputeConfig, device: torch.device | None = None, autocasts: bool = True
) -> Compute:
    """Resolves ``config`` (with ``device``: its threads and precision on that device) and
    applies it to this process: the CPU threads and the float32 settings.

    ``autocasts``: whether the command has forward passes that :func:`autocast` runs in bf16;
    a command without (small float32 networks) runs, and records, ``fp32`` at any precision.
    """
    device = resolve_device(config.device) if device is None else device
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    precision = resolve_precision(config.precision, device) if autocasts else "fp32"
    apply_precision(precision)
    return Compute(device, precision, torch.get_num_threads())


def autocast(device: torch.device, precision: str):
    """The context that runs a forward pass at ``precision`` on ``device``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16)
