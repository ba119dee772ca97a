"""Version-less ids: ``minari.load_dataset("s2p/walker-walk-mixed")`` loads the newest version.

Minari 0.5 requires ``-vN`` in every id and resolves an id by joining it onto
``MINARI_DATASETS_PATH``. A version-less folder or symlink beside the dataset would make the
plain call work, but it crashes ``minari.list_local_datasets()`` (and ``minari list local``),
which parse a version out of every folder name. So instead ``import s2p_gym`` wraps
``minari.load_dataset`` once: ids in the ``s2p/`` namespace without a version resolve to the
newest local ``-vN``; every other id goes to Minari untouched. Ids are read by
:mod:`s2p_gym.data.ids`.

Nothing can be downloaded (the datasets are simulated, not hosted), so for an s2p id that is
not built yet, ``download=True`` builds it here instead: the same bytes as
``s2p-gym datasets build <task>-<kind>``, one worker per core, with a progress bar.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

from s2p_gym.data.ids import NAMESPACE, DatasetId, split_version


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
    if target.augmented and target.task == "walker-run" and not target.states_only:
        states = f"{NAMESPACE}/walker-run-{target.kind}-states"
        return f"s2p-gym zero-shot walker-run --states-dataset {states} --generator ..."
    if target.augmented:
        source = dataclasses.replace(target, augmented=False, version=None)
        return f"s2p-gym augment --dataset {source} --generator ... --dynamics ..."
    states = " --states-only" if target.states_only else ""
    return f"s2p-gym datasets build {target.task}-{target.kind}{states}"


def build_on_first_load(dataset_id: str) -> str:
    """Makes the dataset ``dataset_id`` names and returns its versioned id: a real one is built
    at its default size, one worker per core; an augmented one (``-s2p``) is augmented from
    its real dataset (built first if need be) with the zoo's models of its task.

    Raises:
        FileNotFoundError: for an id this cannot make (zero-shot ids, an augmented id whose
            task the zoo lacks), naming the command that does.
    """
    from s2p_gym import zoo
    from s2p_gym.data.build import DATASET_VERSION

    target = DatasetId.parse(dataset_id)
    zero_shot = target.task == "cheetah-jump" or (target.task == "walker-run" and target.augmented)
    augmentable = not target.states_only and zoo.has_entry(target.task)
    if (
        zero_shot
        or target.version not in (None, DATASET_VERSION)
        or (target.augmented and not augmentable)
    ):
        raise FileNotFoundError(
            f"Dataset {dataset_id} cannot be made on first load: make it with "
            f"`{command_that_makes(dataset_id)}`."
        )
    return _augment_with_zoo(target) if target.augmented else _build(target)


def _build(target: DatasetId) -> str:
    import os

    from s2p_gym.data.build import BuildConfig, build_dataset

    workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    config = BuildConfig(
        name=f"{target.task}-{target.kind}", states_only=target.states_only, workers=workers or 1
    )
    return build_dataset(config)["dataset_id"]


def _augment_with_zoo(target: DatasetId) -> str:
    import minari

    from s2p_gym.augment import AugmentConfig, augment

    source = dataclasses.replace(target, augmented=False, version=None)
    minari.load_dataset(str(source), download=True)  # built first when missing
    return augment(AugmentConfig(dataset=str(source)))["dataset_id"]


def install_versionless_ids() -> None:
    """Wraps ``minari.load_dataset`` (idempotent); see the module docstring."""
    import minari
    import minari.storage.local as local

    original = minari.load_dataset
    if getattr(original, "resolves_s2p_versionless_ids", False):
        return

    @functools.wraps(original)
    def load_dataset(dataset_id: str, download: bool = False):
        from s2p_gym.data.build import datasets_root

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
            resolved = build_on_first_load(dataset_id)
        return original(resolved, False)

    load_dataset.resolves_s2p_versionless_ids = True  # type: ignore[attr-defined]
    minari.load_dataset = load_dataset
    local.load_dataset = load_dataset
