"""Small file helpers: atomic writes, weight hashes and the pictures people look at."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "append_csv_row",
    "atomic_path",
    "frame_strip",
    "process_alive",
    "writer_pid",
    "save_gif",
    "save_strip",
    "weights_sha256",
    "write_json",
]


class atomic_path:
    """Context manager giving a temporary path beside ``path``, renamed onto it on success.

    Nothing is left at ``path`` if the block raises; an existing ``path`` is refused unless
    ``overwrite`` is True.
    """

    def __init__(self, path: str | os.PathLike, overwrite: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists; pass overwrite/--force to replace it.")
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def __enter__(self) -> Path:
        handle, name = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent
        )
        os.close(handle)
        self._temp = Path(name)
        return self._temp

    def __exit__(self, exc_type, exc, traceback) -> None:
        if exc_type is None:
            # mkstemp creates 0600 files; give the result the permissions of a plain open().
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self._temp, 0o666 & ~umask)
            os.replace(self._temp, self.path)
        else:
            self._temp.unlink(missing_ok=True)


def process_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this machine: tells a staging folder whose writer died
    (removable) from one still being written."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def writer_pid(name: str, marker: str) -> int | None:
    """The pid that a staging folder's name carries after ``marker`` (``<marker><pid>-...`` or
    ``...<marker><pid>``), or None if it carries none."""
    _, found, rest = name.partition(marker)
    pid = rest.split("-", 1)[0]
    return int(pid) if found and pid.isdigit() else None


def weights_sha256(path: str | os.PathLike) -> str:
    """One SHA-256 over a model's weights: the ``.safetensors`` files of a folder (each name,
    then its bytes, in name order), a ``.safetensors`` file, or the file a path stem names
    (``<policies>/reacher-easy/expert``). Records name models by it, so that a model retrained
    under the same path is told apart."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.safetensors"))
    else:
        files = [path if path.suffix == ".safetensors" else path.with_suffix(".safetensors")]
    if not files or not all(file.is_file() for file in files):
        raise FileNotFoundError(f"No .safetensors weights at {path}.")
    digest = hashlib.sha256()
    for file in files:
        digest.update(file.name.encode())
        with open(file, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def write_json(path: str | os.PathLike, payload: Any, overwrite: bool = True) -> Path:
    """Writes ``payload`` as indented JSON, atomically."""
    with atomic_path(path, overwrite=overwrite) as temp:
        temp.write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    return Path(path)


def append_csv_row(path: str | os.PathLike, header: Sequence[str], row: Sequence) -> None:
    """Appends ``row`` (values for the columns ``header``) to a CSV log.

    A new file gets ``header`` first. When ``header`` names columns the file lacks (a resumed
    run that logs more, or other, figures), the file is rewritten once, atomically, with the
    union of the columns, so that no value ever lands under another column's name; columns
    a row has no value for stay empty.
    """
    import csv

    if len(header) != len(row):
        raise ValueError(f"{len(header)} column names for {len(row)} values.")
    path = Path(path)
    values = dict(zip(header, row, strict=True))
    if not path.exists():
        with open(path, "w", newline="") as handle:
            csv.writer(handle).writerow(header)
    with open(path, newline="") as handle:
        columns = next(csv.reader(handle), [])
    missing = [name for name in header if name not in columns]
    if missing:
        with open(path, newline="") as handle:
            records = list(csv.DictReader(handle))
        columns = columns + missing
        with atomic_path(path, overwrite=True) as temp, open(temp, "w", newline="") as handle:
            writer = csv.DictWriter(handle, columns)
            writer.writeheader()
            writer.writerows(records)
    with open(path, "a", newline="") as handle:
        csv.writer(handle).writerow([values.get(name, "") for name in columns])


def _as_frames(frames: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
    array = np.asarray(frames)
    if array.ndim != 4 or array.shape[-1] != 3 or array.dtype != np.uint8:
        raise ValueError(
            f"Expected uint8 frames of shape (T, H, W, 3), got {array.dtype} {array.shape}."
        )
    if len(array) == 0:
        raise ValueError("Expected at least one frame.")
    return array


def frame_strip(frames: Sequence[np.ndarray] | np.ndarray, max_frames: int = 8) -> np.ndarray:
    """Picks up to ``max_frames`` evenly spaced frames and lays them side by side."""
    array = _as_frames(frames)
    picks = np.linspace(0, len(array) - 1, min(max_frames, len(array))).round().astype(int)
    return np.concatenate(list(array[picks]), axis=1)


def save_strip(
    path: str | os.PathLike, frames: Sequence[np.ndarray] | np.ndarray, max_frames: int = 8
) -> Path:
    """Saves :func:`frame_strip` of ``frames`` as a PNG, atomically."""
    from PIL import Image

    with atomic_path(path, overwrite=True) as temp:
        Image.fromarray(frame_strip(frames, max_frames)).save(temp, format="PNG")
    return Path(path)


def save_gif(
    path: str | os.PathLike,
    frames: Sequence[np.ndarray] | np.ndarray,
    fps: int = 25,
    scale: int = 1,
) -> Path:
    """Saves ``frames`` as a looping GIF, optionally upscaled ``scale`` times, atomically."""
    from PIL import Image

    array = _as_frames(frames)
    if scale > 1:
        array = array.repeat(scale, axis=1).repeat(scale, axis=2)
    # Each frame gets its own palette by the fast octree: the default median cut costs ten
    # times as long, which on a whole evaluation episode is seconds.
    images = [Image.fromarray(frame).quantize(method=Image.Quantize.FASTOCTREE) for frame in array]
    with atomic_path(path, overwrite=True) as temp:
        images[0].save(
            temp,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=max(20, round(1000 / fps)),
            loop=0,
        )
    return Path(path)
