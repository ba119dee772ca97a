"""First-load building: what ``minari.load_dataset("s2p/...", download=True)`` does for a
dataset that is not built yet (the datasets are simulated, not hosted).

A real id is built as ``s2p-gym datasets build <task>-<kind>`` builds it (the same bytes), one
worker per core, with a progress bar; an augmented id (``-s2p``) is augmented from its real
dataset (built first if need be) with the zoo's models of its task, and a ``-states-s2p`` id
from its states-only dataset with the zoo's dynamics alone (``augment --states-only``).
``import s2p_gym`` installs :func:`build_on_first_load` as the builder of
:mod:`s2p_gym.data.minari_ids`: it runs the pipeline, which sits above the data layer that
resolves the ids.
"""

from __future__ import annotations

import dataclasses
import os

import minari

from s2p_gym import zoo
from s2p_gym.augment import AugmentConfig, augment
from s2p_gym.data.build import DATASET_VERSION, BuildConfig, build_dataset
from s2p_gym.data.ids import DatasetId
from s2p_gym.data.minari_ids import command_that_makes

__all__ = ["build_on_first_load"]


def build_on_first_load(dataset_id: str) -> str:
    """Makes the dataset ``dataset_id`` names and returns its versioned id: a real one is built
    at its default size, one worker per core; an augmented one (``-s2p``, ``-states-s2p``) is
    augmented from its real dataset (``-states`` for ``-states-s2p``; built first if need
    be) with the zoo's models of its task.

    Raises:
        FileNotFoundError: for an id this cannot make (zero-shot ids, an augmented id whose
            task the zoo lacks), naming the command that does.
    """
    target = DatasetId.parse(dataset_id)
    zero_shot = target.task == "cheetah-jump" or (
        target.task == "walker-run" and target.augmented and not target.states_only
    )
    augmentable = zoo.has_entry(target.task)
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
    workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    config = BuildConfig(
        name=f"{target.task}-{target.kind}", states_only=target.states_only, workers=workers or 1
    )
    return build_dataset(config)["dataset_id"]


def _augment_with_zoo(target: DatasetId) -> str:
    source = dataclasses.replace(target, augmented=False, version=None)
    minari.load_dataset(str(source), download=True)  # built first when missing
    config = AugmentConfig(dataset=str(source), states_only=target.states_only)
    return augment(config)["dataset_id"]
