"""The dataset versions: what made the bytes of every ``s2p/<task>-<kind>-v<N>``, in one table.

A dataset's bytes are a function of its recipe: the behaviour policy it samples (expert and
mixed), the step count, the build seed and the frame size, with the code of
:mod:`s2p_gym.data.build` and the simulator pair that ``pyproject.toml`` pins. When any of them
changes (so far only ever a retrained shipped policy), the build gets a new version: results,
zoo cards and docs recorded on the old bytes then keep naming data that can be told apart from
today's, and the old version stays in the table, saying what made it and why today's package
can or cannot build it again.

- ``s2p-gym datasets build <task>-<kind>`` writes the newest version of its row (the current
  one); ``<task>-<kind>-v<N>`` builds version N when the policies at hand are the ones it
  recorded, and is refused otherwise with the version to use (:func:`check_buildable`).
- A states-only dataset (``-states``) is its pixel build's recipe without the pixels: the
  same version.
- A dataset made from another one (``-s2p`` and ``augment --name`` datasets, the zero-shot
  ones) takes the version of the real dataset it was made from and records that source's
  versioned id in its card: ``s2p/cheetah-run-mixed-s2p-v0`` was imagined from
  ``s2p/cheetah-run-mixed-v0`` (with whatever models its card names). The cheetah-jump
  datasets, relabelled cheetah-run ones, follow cheetah-run's rows.
- Retraining a shipped policy means adding its hash to :data:`_POLICY_HISTORY` (and a row to
  the versions table of ``datasets/README.md``): ``tests/test_datasets.py`` fails while the
  newest version of a row is not what the shipped policies build.

The policy hash is :func:`~s2p_gym.data.behaviour.policy_identity`'s, over every weight file of
the task's folder, which is what the dataset cards record: an expert dataset changes version
with its folder even where only the snapshots changed (it has not happened: every retraining
replaced the expert too).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from s2p_gym.data.behaviour import KINDS, policy_folder, policy_identity
from s2p_gym.data.ids import DatasetId, split_version
from s2p_gym.tasks import TASKS

__all__ = [
    "DatasetVersion",
    "UnbuildableVersionError",
    "VERSIONS",
    "base_name",
    "check_buildable",
    "current_id",
    "current_version",
    "derived_version",
    "find_version",
    "version_of_build",
    "version_of_card",
    "versions_of",
]


@dataclass(frozen=True)
class DatasetVersion:
    """One version of a dataset: what its bytes were made from.

    Attributes:
        version: The ``-v<N>`` of the id.
        policy_sha256: The behaviour policies' weight hash
            (:func:`~s2p_gym.data.behaviour.policy_identity`); ``None``: uniform random actions.
        policy: What that policy was, and the commit that shipped it.
        steps, seed, image_size: The recipe's ``datasets build`` options.
    """

    version: int
    policy_sha256: str | None
    policy: str
    steps: int = 50_000
    seed: int = 0
    image_size: int = 64


# Every behaviour policy a task has shipped with, oldest first (the hash of the task's folder in
# each commit that changed it, from `git log -- s2p_gym/policies/shipped datasets/policies`).
# The i-th one made version i of the task's expert and mixed datasets.
_POLICY_HISTORY: dict[str, tuple[tuple[str, str], ...]] = {
    "reacher-easy": (
        (
            "ee664a5dd3c65aa4c266930a80382bec994f6250cc1fb9ffde5bb3d6d2507fee",
            "100k-step SAC, shipped in b512cce",
        ),
    ),
    "ball-in-cup-catch": (
        (
            "10f47999ee7020e1d651f56689d98e642107bdc9f9cc3be1cf011c5508d57efe",
            "60k-step SAC, shipped in d8e85b1",
        ),
    ),
    "cartpole-swingup": (
        (
            "2f93bc60a84005ddabc15133078e2f79d47244cbbce0ddfbf0a2dc8c10dbc6be",
            "50k-step SAC, shipped in d8e85b1",
        ),
        (
            "d22ed7cf0c55118ec56322bef6a9e9e205f27df6ec63c8dfcfa8ae8898333f81",
            "100k-step SAC, shipped in f80cd0d",
        ),
    ),
    "cheetah-run": (
        (
            "18dbc72b3ed27fa28531dd8e62f4163121eaed2f185789c43ef13aed21d6214f",
            "120k-step SAC, shipped in 8b94696",
        ),
        (
            "a82322011f11e9394958ae034432a5b5b00d3b34674770bbef97b1cf479d34d0",
            "500k-step SAC, shipped in f80cd0d",
        ),
    ),
    "finger-spin": (
        (
            "5519faca176ab335d65d79a64be90aae6f5e862b136b472aea22fdd322570ab4",
            "60k-step SAC, shipped in 526d698",
        ),
        (
            "90c2990f6c4412a4ef2c22bf15e4382bc016d8901ad330dbd2e20e5a63cd2ecf",
            "500k-step SAC, shipped in d56567c",
        ),
    ),
    "walker-run": (
        (
            "4d1be0c51300cd4a46214f4f50de0c88776124b33a5676ad278f7de96db00d81",
            "40k-step SAC, shipped in 65dc80f",
        ),
        (
            "32d8af7e817be065e72c8bfe8d1cf699b9604025b091da17a3c5ed1b10ffb0d2",
            "100k-step SAC, shipped in 2a541c0",
        ),
        (
            "2016049f18e5b7b4d388bec90e281bfc1f3906190a40ab9f79c9e0bdb59f0ee9",
            "500k-step SAC, shipped on 2026-12-24",
        ),
    ),
    "walker-walk": (
        (
            "58a38131d74c282d8864f79fc2eda89c0ed77ca34d295d3bb4b28e8bb09d642d",
            "60k-step SAC, shipped in 6d75ee6",
        ),
        (
            "d58c271cda838593d4a4fe15462120a84c4c2e08d18505550f4561983dc91065",
            "410k-step SAC, shipped in 9858266",
        ),
    ),
}


def _table() -> dict[str, tuple[DatasetVersion, ...]]:
    table = {}
    for task, spec in TASKS.items():
        if spec.models_from:  # cheetah-jump: relabelled cheetah-run data follows its rows
            continue
        history = _POLICY_HISTORY[task]
        for kind in KINDS:
            if kind == "random":
                table[f"{task}-{kind}"] = (DatasetVersion(0, None, "uniform random actions"),)
            else:
                table[f"{task}-{kind}"] = tuple(
                    DatasetVersion(version, sha256, what)
                    for version, (sha256, what) in enumerate(history)
                )
    return table


VERSIONS: dict[str, tuple[DatasetVersion, ...]] = _table()
"""``<task>-<kind>`` -> its versions, oldest first: the newest is the current one."""


class UnbuildableVersionError(FileNotFoundError):
    """A versioned id that is not built and that this package cannot build: an old version
    whose behaviour policy no longer ships, or a version the table does not have. The message
    names the version to use."""


def _target(dataset: str | DatasetId) -> DatasetId:
    return dataset if isinstance(dataset, DatasetId) else DatasetId.parse(dataset)


def base_name(dataset: str | DatasetId) -> str:
    """The ``<task>-<kind>`` row whose versions ``dataset`` follows: its own, its pixel build's
    for ``-states``, its source's for ``-s2p``, cheetah-run's for the cheetah-jump datasets.

    Raises:
        ValueError: for an id outside the grammar of :mod:`s2p_gym.data.ids`.
    """
    target = _target(dataset)
    task = TASKS[target.task].models_from or target.task
    return f"{task}-{target.kind}"


def versions_of(dataset: str | DatasetId) -> tuple[DatasetVersion, ...]:
    """The versions of ``dataset``'s row (:func:`base_name`), oldest first."""
    return VERSIONS[base_name(dataset)]


def current_version(dataset: str | DatasetId) -> int:
    """The version ``datasets build`` (or the augmentation of a current build) writes today."""
    return versions_of(dataset)[-1].version


def current_id(dataset: str | DatasetId) -> str:
    """``dataset`` (versioned or not) at its current version."""
    target = _target(dataset)
    return str(target.with_version(current_version(target)))


def find_version(dataset: str | DatasetId) -> DatasetVersion:
    """The version ``dataset`` names (the current one for a version-less id).

    Raises:
        UnbuildableVersionError: the table has no such version; the message names the
            versions it has.
    """
    target = _target(dataset)
    versions = versions_of(target)
    if target.version is None:
        return versions[-1]
    for entry in versions:
        if entry.version == target.version:
            return entry
    known = ", ".join(f"v{entry.version}" for entry in versions)
    raise UnbuildableVersionError(
        f"{target} is no version of {target.with_version(None)}: its versions are {known}; "
        f"use {current_id(target)} (the current one)."
    )


def _source_clause(target: DatasetId) -> str:
    """How ``target`` relates to the row its version follows, for the messages."""
    base = DatasetId.parse(base_name(target)).with_version(target.version)
    if not target.augmented and target.task == base.task:  # built itself (states only or not)
        return f"{target} was"
    return f"{target} is made from {base}, which was"


def check_buildable(dataset: str | DatasetId, policies: str | Path | None = None) -> DatasetVersion:
    """The version ``dataset`` names, when the policies at hand still build it: ``policies``
    (a folder of ``<task>/`` policy folders, as ``datasets build --policies`` takes), unset:
    the shipped ones. A random dataset needs none.

    Raises:
        UnbuildableVersionError: the version's behaviour policy is not the one at hand (or the
            table has no such version); the message names the version to use instead.
        FileNotFoundError: the task has no policy folder there at all.
    """
    target = _target(dataset)
    entry = find_version(target)
    if entry.policy_sha256 is None:
        return entry
    base = DatasetId.parse(base_name(target))
    have = policy_identity(policy_folder(base.task, policies))["weights_sha256"]
    if have == entry.policy_sha256:
        return entry
    where = (
        "a behaviour policy this package no longer ships"
        if policies is None
        else f"a behaviour policy other than the one in {Path(policies) / base.task} (whose "
        f"weights hash to {have})"
    )
    instead = f"use {current_id(target)}"
    if entry.version == current_version(target):
        instead = "build it with the shipped policies (leave --policies out)"
    raise UnbuildableVersionError(
        f"{_source_clause(target)} built from {where} ({entry.policy}, weights hash "
        f"{entry.policy_sha256}); {instead}, or pass --policies with a folder holding that "
        "policy."
    )


def derived_version(source_id: str) -> int:
    """The version of a dataset made from the versioned ``source_id``: the source's own, so
    that the made dataset's id says which bytes it comes from.

    Raises:
        ValueError: ``source_id`` has no version (resolve a version-less id first).
    """
    version = split_version(source_id)[1]
    if version is None:
        raise ValueError(
            f"A dataset made from {source_id} takes its version: pass the versioned id (e.g. "
            f"{source_id}-v0), or resolve it with s2p_gym.data.minari_ids.resolve_dataset_id."
        )
    return version


def version_of_build(dataset_id: str, policy_sha256: str | None) -> int | None:
    """The version of ``dataset_id``'s row whose behaviour policy has the weight hash
    ``policy_sha256`` (``None``: random actions); ``None`` where no version has it (policies of
    one's own) or the id is outside the table. A build made before its dataset's version bump
    holds a later version's bytes under ``-v0``: this tells which."""
    try:
        target = DatasetId.parse(dataset_id)
        versions = versions_of(target)
    except (ValueError, KeyError):
        return None
    if target.augmented or target.task != DatasetId.parse(base_name(target)).task:
        return None  # made from another dataset: its card names the source, not a policy
    named = [entry for entry in versions if entry.version == target.version]
    if named and named[0].policy_sha256 == policy_sha256:
        return target.version  # what the id says (versions may share a policy)
    for entry in versions:
        if entry.policy_sha256 == policy_sha256:
            return entry.version
    return None


def version_of_card(card: dict) -> int | None:
    """:func:`version_of_build` of the build a dataset card describes, from the policy hash it
    records; ``None`` for a card that records none (built before cards named policies)."""
    if "policy" not in card:
        return None
    policy = (card["policy"] or {}).get("weights_sha256")
    return version_of_build(card.get("dataset_id", ""), policy)
