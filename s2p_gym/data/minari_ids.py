"""Version-less ids: ``minari.load_dataset("s2p/walker-walk-mixed")`` loads the newest version.

Minari 0.5 requires ``-vN`` in every id and resolves an id by joining it onto
``MINARI_DATASETS_PATH``. A version-less folder or symlink beside the dataset would make the
plain call work, but it crashes ``minari.list_local_datasets()`` (and ``minari list local``),
which parse a version out of every folder name. So instead ``import s2p_gym`` wraps
``minari.load_dataset`` once: ids in the ``s2p/`` namespace without a version resolve to the
newest local ``-vN``; every other id goes to Minari untouched. Ids are read by
:mod:`s2p_gym.data.ids`.

Nothing can be downloaded (the datasets are simulated, not hosted), so for an s2p id that is
not built yet, ``download=True`` calls the builder that ``import s2p_gym`` installs
(:func:`s2p_gym.first_load.build_on_first_load`: building and augmenting sit above the data
layer).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from pathlib import Path

import minari
import minari.storage.local as local

from s2p_gym.data.build import datasets_root
from s2p_gym.data.ids import NAMESPACE, DatasetId, split_version

Builder = Callable[[str], str]
"""Makes the dataset a version-less or versioned s2p id names; returns its versioned id."""


def resolve_dataset_id(dataset_id: str, root: Path) -> str:
    """``s2p/<name>`` -> ``s2p/<name>-v<newest local>``; other ids are returned unchanged.

    Raises:
        FileNotFoundError: for a version-less s2p id with no local version, naming the
            command that makes it.
    """
    name, version = split_version(dataset_id)
    if not name.startswith(f"{NAMESPACE}/") or version is not None:
        return dataset_id
    name = name.removeprefix(f"{NAMESPACE}/")
    versions = []
    namespace = root / NAMESPACE
    if namespace.is_dir():
        for path in namespace.iterdir():
            stem, local_version = split_version(path.name)
            if local_version is not None and stem == name and (path / "data").is_dir():
                versions.append(local_version)
    if not versions:
        raise FileNotFoundError(
            f"No local version of dataset {dataset_id} under {root}. Make it with "
            f"`{command_that_makes(dataset_id)}` (or point MINARI_DATASETS_PATH at the folder "
            "that holds it)."
        )
    return f"{dataset_id}-v{max(versions)}"


def command_that_makes(dataset_id: str) -> str:
    """The ``s2p-gym`` command that writes ``dataset_id`` (an id of another form: the
    augmentation, whose ``--name`` may be any id)."""
    try:
        target = DatasetId.parse(dataset_id)
    except ValueError:
        return f"s2p-gym augment --dataset ... --generator ... --dynamics ... --name {dataset_id}"
    real = f"{NAMESPACE}/cheetah-run-{target.kind}"
    if target.task == "cheetah-jump":
        return f"s2p-gym zero-shot cheetah-jump --dataset {real} --generator ... --dynamics ..."
    if target.augmented and target.states_only:
        source = dataclasses.replace(target, augmented=False, version=None)
        return f"s2p-gym augment --dataset {source} --states-only --dynamics ..."
    if target.augmented and target.task == "walker-run":
        states = f"{NAMESPACE}/walker-run-{target.kind}-states"
        return f"s2p-gym zero-shot walker-run --states-dataset {states} --generator ..."
    if target.augmented:
        source = dataclasses.replace(target, augmented=False, version=None)
        return f"s2p-gym augment --dataset {source} --generator ... --dynamics ..."
    states = " --states-only" if target.states_only else ""
    return f"s2p-gym datasets build {target.task}-{target.kind}{states}"


def install_versionless_ids(build_missing: Builder | None = None) -> None:
    """Wraps ``minari.load_dataset`` (once; a later call only replaces the builder); see the
    module docstring. ``build_missing`` makes a missing dataset for ``download=True``; unset,
    ``download=True`` names the command that makes it."""
    original = minari.load_dataset
    if getattr(original, "resolves_s2p_versionless_ids", False):
        original.build_missing = build_missing  # type: ignore[attr-defined]
        return

    @functools.wraps(original)
    def load_dataset(dataset_id: str, download: bool = False):
        if not dataset_id.startswith(f"{NAMESPACE}/"):
            return original(dataset_id, download)
        try:
            resolved = resolve_dataset_id(dataset_id, datasets_root())
            missing = not (datasets_root() / resolved / "data").is_dir()
        except FileNotFoundError as error:
            if not download:
                raise FileNotFoundError(f"{error} Or pass download=True to build it now.") from None
            missing = True
        if missing:
            if not download:
                raise FileNotFoundError(
                    f"Dataset {dataset_id} is not built under {datasets_root()}. Build it with "
                    f"`{command_that_makes(dataset_id)}`, or pass download=True."
                )
            if load_dataset.build_missing is None:
                raise FileNotFoundError(
                    f"Dataset {dataset_id} is not built: make it with "
                    f"`{command_that_makes(dataset_id)}`."
                )
            resolved = load_dataset.build_missing(dataset_id)
        return original(resolved, False)

    load_dataset.resolves_s2p_versionless_ids = True  # type: ignore[attr-defined]
    load_dataset.build_missing = build_missing  # type: ignore[attr-defined]
    minari.load_dataset = load_dataset
    local.load_dataset = load_dataset
