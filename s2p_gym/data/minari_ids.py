"""Version-less ids: ``minari.load_dataset("s2p/walker-walk-mixed")`` loads the newest version.

Minari 0.5 requires ``-vN`` in every id and resolves an id by joining it onto
``MINARI_DATASETS_PATH``. A version-less folder or symlink beside the dataset would make the
plain call work, but it crashes ``minari.list_local_datasets()`` (and ``minari list local``),
which parse a version out of every folder name. So instead ``import s2p_gym`` wraps
``minari.load_dataset`` once: ids in the ``s2p/`` namespace without a version resolve to the
newest local ``-vN``; every other id goes to Minari untouched.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

NAMESPACE_PREFIX = "s2p/"
_VERSIONED = re.compile(r"-v(\d+)$")


def resolve_dataset_id(dataset_id: str, root: Path) -> str:
    """``s2p/<name>`` -> ``s2p/<name>-v<newest local>``; other ids are returned unchanged.

    Raises:
        FileNotFoundError: for a version-less s2p id with no local version, naming the
            command that builds it.
    """
    if not dataset_id.startswith(NAMESPACE_PREFIX) or _VERSIONED.search(dataset_id):
        return dataset_id
    name = dataset_id[len(NAMESPACE_PREFIX) :]
    versions = []
    namespace = root / NAMESPACE_PREFIX.rstrip("/")
    if namespace.is_dir():
        for path in namespace.iterdir():
            match = _VERSIONED.search(path.name)
            if match and path.name[: match.start()] == name and (path / "data").is_dir():
                versions.append(int(match.group(1)))
    if not versions:
        raise FileNotFoundError(
            f"No local version of dataset {dataset_id} under {root}. Build it with "
            f"`s2p-gym datasets build {name.removesuffix('-states')}` "
            "(or point MINARI_DATASETS_PATH at the folder that holds it)."
        )
    return f"{dataset_id}-v{max(versions)}"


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

        return original(resolve_dataset_id(dataset_id, datasets_root()), download)

    load_dataset.resolves_s2p_versionless_ids = True  # type: ignore[attr-defined]
    minari.load_dataset = load_dataset
    local.load_dataset = load_dataset
