"""Checkpoints as a folder: ``<name>.safetensors`` (tensors) beside ``<name>.json`` (config).

No pickle anywhere: a checkpoint a user hands us is only ever parsed as safetensors and JSON.
Both files are written atomically, so an interrupted save keeps the previous checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from s2p_gym.io import atomic_path, write_json

__all__ = [
    "config_from_dict",
    "save_tensors",
    "load_tensors",
    "module_to_tensors",
    "module_state_from_tensors",
    "optimizer_to_tensors",
    "optimizer_from_tensors",
    "random_state",
    "restore_random_state",
]


Config = TypeVar("Config")


def config_from_dict(
    cls: type[Config],
    data: Mapping[str, Any],
    name: str,
    optional: Iterable[str] = (),
    hint: str = "",
) -> Config:
    """``cls(**data)`` for the dataclass ``cls`` read back from a checkpoint's JSON: a key that
    is not one of its fields is an error, never dropped, and so is a missing one unless
    ``optional`` names it (a default would build another model than the one saved). ``name``
    and ``hint`` go into the message."""
    known = {field.name for field in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    missing = sorted(known - set(data) - set(optional))
    if unknown or missing:
        raise ValueError(
            f"Not a {name}: unknown keys {unknown}, missing keys {missing}."
            + (f" {hint}" if hint else "")
        )
    return cls(**data)


def save_tensors(directory: str | os.PathLike, name: str, tensors: dict, config: dict) -> Path:
    """Writes ``directory/name.safetensors`` and ``directory/name.json``."""
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    contiguous = {key: value.detach().contiguous().cpu() for key, value in tensors.items()}
    with atomic_path(directory / f"{name}.safetensors", overwrite=True) as temp:
        save_file(contiguous, str(temp))
    write_json(directory / f"{name}.json", config)
    return directory / f"{name}.safetensors"


def load_tensors(directory: str | os.PathLike, name: str) -> tuple[dict, dict[str, Any]]:
    """Reads what :func:`save_tensors` wrote; a clear error names a missing file."""
    from safetensors.torch import load_file

    directory = Path(directory)
    weights, config = directory / f"{name}.safetensors", directory / f"{name}.json"
    for path in (weights, config):
        if not path.is_file():
            raise FileNotFoundError(
                f"Checkpoint file {path} is missing; expected {name}.safetensors and "
                f"{name}.json in {directory}."
            )
    return load_file(str(weights)), json.loads(config.read_text())


def module_to_tensors(module, name: str) -> dict:
    """A module's state dict under ``<name>.``, to share one safetensors file with others."""
    return {f"{name}.{key}": value for key, value in module.state_dict().items()}


def module_state_from_tensors(tensors: dict, name: str) -> dict:
    """The state dict :func:`module_to_tensors` stored under ``name`` (empty if none)."""
    prefix = name + "."
    return {key[len(prefix) :]: value for key, value in tensors.items() if key.startswith(prefix)}


def optimizer_to_tensors(optimizer, prefix: str) -> tuple[dict, dict]:
    """Flattens an optimizer's state into named tensors plus its JSON-able hyperparameters."""
    import torch

    state_dict = optimizer.state_dict()
    tensors = {}
    for index, state in state_dict["state"].items():
        for key, value in state.items():
            tensor = value if torch.is_tensor(value) else torch.tensor(value)
            tensors[f"{prefix}.{index}.{key}"] = tensor
    return tensors, {"param_groups": state_dict["param_groups"]}


def optimizer_from_tensors(optimizer, prefix: str, tensors: dict, meta: dict) -> None:
    """Restores what :func:`optimizer_to_tensors` flattened."""
    state: dict[int, dict] = {}
    for name, tensor in tensors.items():
        if not name.startswith(prefix + "."):
            continue
        index, key = name[len(prefix) + 1 :].split(".", 1)
        state.setdefault(int(index), {})[key] = tensor
    # How the update runs (a loop per parameter or multi-tensor kernels) is this code's choice,
    # not a hyperparameter of the saved run: the live optimiser's is kept.
    implementation = [
        {key: group[key] for key in ("foreach", "fused") if key in group}
        for group in optimizer.param_groups
    ]
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    for group, kept in zip(optimizer.param_groups, implementation, strict=True):
        group.update(kept)


def random_state(device, rng=None) -> tuple[dict, dict]:
    """A trainer's random streams, to checkpoint beside its weights: torch's CPU generator
    and, on a CUDA ``device``, its CUDA generator (tensors ``rng.torch``, ``rng.cuda``), and
    the state of the numpy ``rng`` (JSON, ``{"rng": ...}``; empty without one)."""
    import torch

    tensors = {"rng.torch": torch.get_rng_state()}
    if device.type == "cuda":
        tensors["rng.cuda"] = torch.cuda.get_rng_state(device)
    return tensors, ({} if rng is None else {"rng": rng.bit_generator.state})


def restore_random_state(tensors: dict, meta: dict, device, rng=None) -> None:
    """Restores what :func:`random_state` saved, where the checkpoint holds it: a resumed run
    then draws what the uninterrupted run drew (a CUDA stream only onto a CUDA device)."""
    import torch

    if "rng.torch" in tensors:
        torch.set_rng_state(tensors["rng.torch"])
    if device.type == "cuda" and "rng.cuda" in tensors:
        torch.cuda.set_rng_state(tensors["rng.cuda"], device)
    if rng is not None and "rng" in meta:
        rng.bit_generator.state = meta["rng"]
