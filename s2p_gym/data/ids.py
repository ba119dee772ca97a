"""The one grammar of the package's dataset ids: ``s2p/<task>-<kind>[-states][-s2p][-v<N>]``.

- ``<task>`` is a row of the task table (:mod:`s2p_gym.tasks`) and ``<kind>`` the behaviour
  that collected the data: random, mixed or expert (paper, section 4.1).
- ``-states``: states only, no pixels (``s2p-gym datasets build --states-only``); the zero-shot
  walker-run starts from such a dataset.
- ``-s2p``: S2P's imagined data: transitions imagined by the dynamics ensemble with pixels
  drawn by the generator (``s2p-gym augment``), or real states with generated pixels
  (``s2p-gym zero-shot walker-run``).
- ``-states-s2p``: imagined transitions stored as states only (``s2p-gym augment
  --states-only``, from ``<task>-<kind>`` or ``<task>-<kind>-states``): no generator.
- ``-v<N>``: Minari's version, a new one whenever a dataset's bytes change
  (:mod:`s2p_gym.data.versions`). Without it, ``minari.load_dataset`` resolves the newest
  local version (:mod:`s2p_gym.data.minari_ids`).

The zero-shot datasets keep the kind of the dataset they come from: ``s2p/cheetah-jump-mixed``
is ``s2p/cheetah-run-mixed`` relabelled, ``s2p/walker-run-mixed-s2p`` the pixels generated for
``s2p/walker-run-mixed-states``.
"""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass
from pathlib import Path

from s2p_gym.data.behaviour import KINDS
from s2p_gym.tasks import TASKS

__all__ = ["NAMESPACE", "FORM", "DatasetId", "dataset_name", "split_version"]

NAMESPACE = "s2p"
CARD_FILE = "card.json"
"""The dataset card beside a build's ``data/`` folder: what made it and what it holds."""
FORM = f"{NAMESPACE}/<task>-<kind>[-states][-s2p][-v<N>]"
STATES_SUFFIX = "-states"
AUGMENTED_SUFFIX = "-s2p"
_VERSION = re.compile(r"-v(\d+)$")


def split_version(dataset_id: str) -> tuple[str, int | None]:
    """``"s2p/walker-walk-mixed-v2"`` -> ``("s2p/walker-walk-mixed", 2)``; ``None`` without a
    version. Works on any Minari id, also those outside this grammar (``augment --name``)."""
    match = _VERSION.search(dataset_id)
    if match is None:
        return dataset_id, None
    return dataset_id[: match.start()], int(match.group(1))


def dataset_name(dataset: str) -> str:
    """``s2p/reacher-easy-random[-v0]`` (or a dataset folder) -> ``reacher-easy-random``: what
    a default run folder is named after."""
    return split_version(Path(dataset).name)[0]


@dataclass(frozen=True)
class DatasetId:
    """One s2p dataset id; ``str()`` gives the Minari id, ``DatasetId.parse`` reads one.

    Attributes:
        task: A task of :data:`s2p_gym.tasks.TASKS` (``"walker-walk"``).
        kind: The behaviour policy: one of :data:`s2p_gym.data.behaviour.KINDS`.
        states_only: ``-states``: observations are state vectors, no pixels.
        augmented: ``-s2p``: S2P made it (augmentation or zero-shot); with ``states_only``, the
            imagined transitions of ``augment --states-only``, without pixels.
        version: Minari's ``-v<N>``; ``None``: the newest local version when loading.
    """

    task: str
    kind: str
    states_only: bool = False
    augmented: bool = False
    version: int | None = None

    def __post_init__(self) -> None:
        problem = _problem(self.task, self.kind, self.version)
        if problem:
            raise ValueError(_expected(f"{self.name}{self._version_suffix}", problem))

    @classmethod
    def parse(cls, text: str) -> DatasetId:
        """Reads ``[s2p/]<task>-<kind>[-states][-s2p][-v<N>]`` (the namespace may be left out).

        Raises:
            ValueError: naming the expected form, the known tasks and kinds, and what is wrong.
        """
        body = text.removeprefix(f"{NAMESPACE}/")
        if "/" in body:
            raise ValueError(_expected(text, f"it is not in the {NAMESPACE!r} namespace"))
        name, version = split_version(body)
        augmented = name.endswith(AUGMENTED_SUFFIX)
        name = name.removesuffix(AUGMENTED_SUFFIX)
        states_only = name.endswith(STATES_SUFFIX)
        name = name.removesuffix(STATES_SUFFIX)
        task, _, kind = name.rpartition("-")
        problem = _problem(task, kind, version)
        if problem:
            raise ValueError(_expected(text, problem))
        return cls(task, kind, states_only, augmented, version)

    @classmethod
    def from_id_or_folder(cls, text: str | os.PathLike) -> DatasetId:
        """An id as :meth:`parse` reads it, or a Minari dataset folder
        (``runs/d100k/s2p/cheetah-run-mixed-v0``), read from its name."""
        text = os.fspath(text)
        if "/" in text.removeprefix(f"{NAMESPACE}/") or os.sep in text:
            return cls.parse(Path(text.rstrip("/" + os.sep)).name)
        return cls.parse(text)

    @property
    def name(self) -> str:
        """``<task>-<kind>[-states][-s2p]``: the id without namespace and version."""
        states = STATES_SUFFIX if self.states_only else ""
        augmented = AUGMENTED_SUFFIX if self.augmented else ""
        return f"{self.task}-{self.kind}{states}{augmented}"

    @property
    def _version_suffix(self) -> str:
        return "" if self.version is None else f"-v{self.version}"

    def with_version(self, version: int | None) -> DatasetId:
        """The same dataset at ``version`` (``None``: version-less)."""
        return dataclasses.replace(self, version=version)

    def __str__(self) -> str:
        return f"{NAMESPACE}/{self.name}{self._version_suffix}"


def _problem(task: str, kind: str, version: object) -> str | None:
    """What is wrong with the parts of an id, or ``None``."""
    if kind not in KINDS:  # first: a bad ending (a typo'd suffix) makes the task look wrong too
        return f"{kind!r} is not a kind"
    if task not in TASKS:
        return f"{task!r} is not a task" if task else "it names no task"
    if version is not None and (isinstance(version, bool) or not isinstance(version, int)):
        return f"the version must be an integer, got {version!r}"
    if version is not None and version < 0:
        return f"the version must be >= 0, got {version}"
    return None


def _expected(text: str, problem: str) -> str:
    return (
        f"Dataset id {text!r} is not {FORM}: {problem}. Tasks are {', '.join(TASKS)}; kinds are "
        f"{', '.join(KINDS)} (e.g. {NAMESPACE}/walker-walk-mixed-v1)."
    )
