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
layer). Versions follow the table of :mod:`s2p_gym.data.versions`: a missing versioned id that
today's package can no longer build is refused, with or without ``download=True``, naming the
version to use; a local build that predates its dataset's version bump (its card's policy is a
newer version's) loads with a warning saying which version its bytes are.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from collections.abc import Callable
from pathlib import Path

import minari
import minari.storage.local as local

from s2p_gym.data.build import datasets_root, local_card
from s2p_gym.data.ids import NAMESPACE, DatasetId, split_version
from s2p_gym.data.versions import base_name, check_buildable, current_version, version_of_card

Builder = Callable[[str], str]
"""Makes the dataset a version-less or versioned s2p id names; returns its versioned id."""
Check = Callable[[str, Path], None]
"""Looks at a local build as it loads (its versioned id, the Minari root), e.g. to warn."""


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
    version = ""  # the current one unless an older one is named
    if target.version is not None and target.version != current_version(target):
        version = f"-v{target.version}"
    return f"s2p-gym datasets build {target.task}-{target.kind}{version}{states}"


def refuse_unbuildable(dataset_id: str, root: Path | None = None) -> None:
    """Raises :class:`~s2p_gym.data.versions.UnbuildableVersionError` for a versioned s2p id
    whose version today's package cannot build (an old behaviour policy, a version the table
    lacks). Ids without a version or outside the grammar (``augment --name``) pass, and so does
    a dataset made from another whose source of that version is built under ``root`` (default:
    Minari's): it can still be made from it."""
    try:
        target = DatasetId.parse(dataset_id)
    except ValueError:
        return
    if target.version is None:
        return
    root = root or datasets_root()
    base = DatasetId.parse(base_name(target)).with_version(target.version)
    if target.augmented or target.task != base.task:  # made from base (or its states)
        sources = (base, dataclasses.replace(base, states_only=True))
        if any((root / str(source) / "data").is_dir() for source in sources):
            return
    check_buildable(target)


def warn_if_prebump(dataset_id: str, root: Path) -> None:
    """Warns when the local build of ``dataset_id`` holds another version's bytes: built
    before its dataset's version bump, when every build was ``-v0``, from a policy that the
    table files under a later version."""
    card = local_card(dataset_id, root)
    version = version_of_card(card) if card is not None else None
    if version is None or version == split_version(dataset_id)[1]:
        return
    name = split_version(dataset_id)[0]
    held = f"{name}-v{version}"
    rebuild = ""
    if version == current_version(dataset_id):
        rebuild = (
            f"; `{command_that_makes(name)}` builds it under its own id (then delete "
            f"{root / dataset_id})"
        )
    warnings.warn(
        f"{dataset_id} under {root} holds the bytes of {held}: it was built from that "
        f"version's behaviour policy before the version bump. Results made on it are on "
        f"{held}{rebuild}.",
        stacklevel=3,
    )


def install_versionless_ids(
    build_missing: Builder | None = None, check_loaded: Check | None = None
) -> None:
    """Wraps ``minari.load_dataset`` (once; a later call only replaces the hooks); see the
    module docstring. ``build_missing`` makes a missing dataset for ``download=True``; unset,
    ``download=True`` names the command that makes it. ``check_loaded`` sees every s2p
    dataset as it loads (the layer above warns there about models it knows of)."""
    original = minari.load_dataset
    if getattr(original, "resolves_s2p_versionless_ids", False):
        original.build_missing = build_missing  # type: ignore[attr-defined]
        original.check_loaded = check_loaded  # type: ignore[attr-defined]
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
            refuse_unbuildable(dataset_id, datasets_root())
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
        warn_if_prebump(resolved, datasets_root())
        if load_dataset.check_loaded is not None:
            load_dataset.check_loaded(resolved, datasets_root())
        return original(resolved, False)

    load_dataset.resolves_s2p_versionless_ids = True  # type: ignore[attr-defined]
    load_dataset.build_missing = build_missing  # type: ignore[attr-defined]
    load_dataset.check_loaded = check_loaded  # type: ignore[attr-defined]
    minari.load_dataset = load_dataset
    local.load_dataset = load_dataset
