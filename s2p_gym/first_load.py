"""First-load building: what ``minari.load_dataset("s2p/...", download=True)`` does for a
dataset that is not built yet (the datasets are simulated, not hosted).

A real id is built as ``s2p-gym datasets build <task>-<kind>`` builds it (the same bytes), one
worker per core, with a progress bar: a version-less id as the current version, a versioned
one from the recipe its version recorded (:mod:`s2p_gym.data.versions`), and refused, naming
the version to use, when its behaviour policy no longer ships. An augmented id (``-s2p``) is
augmented from its real dataset of the same version (built first if need be) with the zoo's
models of its task, and a ``-states-s2p`` id from its states-only dataset with the zoo's
dynamics alone (``augment --states-only``). The zero-shot ids are made as their commands
make them, with the zoo's models of the task they borrow from (section 4.4):
``s2p/walker-run-<kind>-s2p`` from walker-run's states with walker-walk's generator
(``zero-shot walker-run``), and
``s2p/cheetah-jump-<kind>`` and its ``-s2p`` from cheetah-run's data with cheetah-run's models
(``zero-shot cheetah-jump``, which writes both).
``import s2p_gym`` installs :func:`build_on_first_load` as the builder of
:mod:`s2p_gym.data.minari_ids`: it runs the pipeline, which sits above the data layer that
resolves the ids. It also installs :func:`warn_if_other_zoo_models`, which checks every local
augmented dataset as it loads: one made with the zoo's models before the zoo's entry was
retrained holds the older models' frames and rewards under the same id.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path

import minari

from s2p_gym import zoo
from s2p_gym.augment import AugmentConfig, augment
from s2p_gym.data.build import build_dataset, local_card, recipe_config
from s2p_gym.data.ids import DatasetId
from s2p_gym.data.minari_ids import command_that_makes, refuse_unbuildable
from s2p_gym.io import weights_sha256
from s2p_gym.tasks import get_task

__all__ = ["build_on_first_load", "warn_if_other_zoo_models"]


def build_on_first_load(dataset_id: str) -> str:
    """Makes the dataset ``dataset_id`` names and returns its versioned id: a real one is built
    from its version's recipe (the current version without one), one worker per core; an
    augmented one (``-s2p``, ``-states-s2p``) is augmented from its real dataset of the same
    version (``-states`` for ``-states-s2p``; built first if need be) with the zoo's models of
    its task; a zero-shot one (module docstring) by its ``zero-shot`` command.

    Raises:
        UnbuildableVersionError: an old version whose behaviour policy no longer ships (or one
            the table lacks), naming the version to use.
        FileNotFoundError: for an id this cannot make (an augmented id whose task the zoo
            lacks, a zero-shot id whose source task the zoo lacks), naming the command that
            does.
    """
    target = DatasetId.parse(dataset_id)
    refuse_unbuildable(dataset_id)
    if target.task == "cheetah-jump" and not target.states_only:
        return _zero_shot(target, "cheetah-run", _cheetah_jump)
    if target.task == "walker-run" and target.augmented and not target.states_only:
        return _zero_shot(target, "walker-walk", _walker_run)
    if target.task == "cheetah-jump" or (target.augmented and not zoo.has_entry(target.task)):
        _refuse(dataset_id)
    return _augment_with_zoo(target) if target.augmented else _build(target)


def _refuse(dataset_id: str) -> None:
    raise FileNotFoundError(
        f"Dataset {dataset_id} cannot be made on first load: make it with "
        f"`{command_that_makes(dataset_id)}`."
    )


def _zero_shot(target: DatasetId, models_of: str, make) -> str:
    if not zoo.has_entry(models_of):
        _refuse(str(target))
    return make(target)


def _cheetah_jump(target: DatasetId) -> str:
    # zero_shot loads torch and the models: `import s2p_gym`, which installs this builder,
    # imports neither
    from s2p_gym.zero_shot import CheetahJumpConfig, cheetah_jump

    # Both ids at the source's version: cheetah-jump-<kind>-v<N> relabels cheetah-run-<kind>-v<N>.
    source = dataclasses.replace(target, task="cheetah-run", augmented=False)
    minari.load_dataset(str(source), download=True)  # built first when missing
    cards = cheetah_jump(CheetahJumpConfig(augment=AugmentConfig(dataset=str(source))))
    return cards["augmented" if target.augmented else "relabelled"]["dataset_id"]


def _walker_run(target: DatasetId) -> str:
    from s2p_gym.zero_shot import WalkerRunConfig, walker_run  # torch: as in _cheetah_jump

    states = dataclasses.replace(target, augmented=False, states_only=True)
    minari.load_dataset(str(states), download=True)  # built first when missing
    return walker_run(WalkerRunConfig(states_dataset=str(states)))["dataset_id"]


def _build(target: DatasetId) -> str:
    workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return build_dataset(recipe_config(str(target), workers=workers or 1))["dataset_id"]


def _augment_with_zoo(target: DatasetId) -> str:
    # The same version: -s2p-v<N> is imagined from -v<N> (the newest local without one).
    source = dataclasses.replace(target, augmented=False)
    minari.load_dataset(str(source), download=True)  # built first when missing
    config = AugmentConfig(dataset=str(source), states_only=target.states_only)
    return augment(config)["dataset_id"]


def warn_if_other_zoo_models(dataset_id: str, root: Path) -> None:
    """Warns when the local dataset ``dataset_id``, made with zoo models (an augmentation, or
    the zero-shot walker-run's pixels by walker-walk's generator), was made with other
    weights than the zoo ships now for them (a retrained entry), or predates cards naming
    their models: its frames and rewards may be an older entry's. Results made on it are on
    those models; the warning says how to remake it."""
    card = local_card(dataset_id, root)
    if card is None or not str(card.get("kind", "")).endswith("s2p"):
        return
    config, recorded = card.get("config", {}), card.get("models")
    if card["kind"] == "s2p":  # an augmentation: the dynamics unless MuJoCo stepped, and a
        entry_task = get_task(card["task"]).model_task  # generator unless none drew
        used = [] if config.get("oracle_dynamics") else ["dynamics"]
        if not (config.get("oracle") or config.get("states_only")):
            used.append("generator")
    else:  # the zero-shot walker-run: walker-walk's generator alone
        entry_task = card.get("models_of", "walker-walk")
        used = ["generator"]
    used = [model for model in used if not config.get(model)]  # the zoo's: no folder named
    if not used or entry_task is None or not zoo.has_entry(entry_task):
        return
    remake = (
        f"Rerun the command its card's config records, with --force, to remake it with "
        f"today's (an id that loads with download=True: delete {root / dataset_id} and load it)."
    )
    if recorded is None:
        warnings.warn(
            f"{dataset_id} under {root} records no model hashes (made before dataset cards "
            f"named their models): it may hold the frames and rewards of an earlier zoo entry "
            f"of {entry_task}. {remake}",
            stacklevel=3,
        )
        return
    today = weights_sha256(zoo.entry(entry_task).folder)
    changed = [model for model in used if recorded.get(f"{model}_sha256") != today]
    if changed:
        warnings.warn(
            f"{dataset_id} under {root} was made with other {' and '.join(changed)} weights "
            f"than the zoo's {entry_task} entry ships now (it was retrained since): results "
            f"made on it are on the older models. {remake}",
            stacklevel=3,
        )
