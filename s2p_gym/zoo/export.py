"""Making a zoo entry from a generator and a dynamics run folder (``s2p-gym zoo export``).

Beside :mod:`s2p_gym.zoo`, which only looks entries up, and above the trainers, whose run
folders it reads.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch

from s2p_gym.checkpoint import save_tensors
from s2p_gym.data.build import build_identity, datasets_root, local_card
from s2p_gym.data.ids import split_version
from s2p_gym.data.minari_ids import resolve_dataset_id
from s2p_gym.data.versions import version_of_card
from s2p_gym.io import write_json
from s2p_gym.models.dynamics import DynamicsEnsemble
from s2p_gym.models.generator import GeneratorConfig, S2PGenerator
from s2p_gym.tasks import get_task
from s2p_gym.training.generator import CHECKPOINT_MARKER, run_checkpoint
from s2p_gym.zoo import CARD, SHARED_GENERATOR, SHIPPED, ZooEntry, entry

__all__ = [
    "card_from_runs",
    "export_entry",
    "local_build_identity",
    "record_unseen_scores",
    "unseen_scores",
]


def _half_precision(module) -> dict:
    """The module's state dict with its parameters in float16 (buffers, such as the state
    statistics and spectral-norm vectors, stay float32: they are small and scale inputs)."""
    parameters = {name for name, _ in module.named_parameters()}
    return {
        name: value.half() if name in parameters and value.is_floating_point() else value
        for name, value in module.state_dict().items()
        if isinstance(value, torch.Tensor)
    }


def export_entry(
    task: str,
    generator_run: str | os.PathLike,
    dynamics_run: str | os.PathLike,
    card: dict[str, Any],
    destination: str | os.PathLike | None = None,
    force: bool = False,
    share_generator: bool = False,
) -> ZooEntry:
    """Writes the zoo entry of ``task`` from a generator and a dynamics run folder, with
    ``card`` (scores, commands) as its card; atomically (a staging folder renamed into place).

    ``destination`` is the zoo root (default: the shipped zoo of this checkout).
    ``share_generator``: ``generator_run`` is another entry of the same zoo root, whose
    generator this entry uses without a copy (the card names it).
    """
    spec = get_task(task)
    generator = S2PGenerator.load(generator_run)
    dynamics = DynamicsEnsemble.load(dynamics_run)
    if generator.config.state_dim != spec.state_dim or dynamics.config.state_dim != spec.state_dim:
        raise ValueError(f"The models' state sizes do not match {task}'s ({spec.state_dim}).")
    root = Path(destination) if destination is not None else SHIPPED
    if share_generator and Path(generator_run).resolve().parent != root.resolve():
        raise ValueError(
            f"A shared generator must be an entry of the same zoo ({root}); got {generator_run}."
        )
    final = root / task
    if final.exists() and not force:
        raise FileExistsError(f"{final} exists; pass force=True (--force) to replace it.")
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{task}.staging-", dir=root))
    try:
        if share_generator:
            card = card | {SHARED_GENERATOR: Path(generator_run).name}
        else:
            generator_meta = json.loads((Path(generator_run) / "generator.json").read_text())
            config = GeneratorConfig.from_dict(generator_meta["config"])
            generator_meta["config"] = config.to_dict()
            save_tensors(staging, "generator", _half_precision(generator), generator_meta)
        dynamics_meta = json.loads((Path(dynamics_run) / "dynamics.json").read_text())
        save_tensors(staging, "dynamics", _half_precision(dynamics), dynamics_meta)
        (staging / CARD).write_text(json.dumps({"task": task, **card}, indent=2) + "\n")
        staging.chmod(0o755)  # mkdtemp's folder is private; an installed zoo is read by all
        if final.exists():
            shutil.rmtree(final)
        staging.rename(final)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return ZooEntry(task, final)


_SCORE_KEYS = tuple(
    f"{who}{region}{metric}"
    for who in ("", "copy_prev_", "tracked_")
    for region in ("", "body_")
    for metric in ("psnr", "ssim")
)


def _scores(evaluation: dict[str, Any]) -> dict[str, Any]:
    """The per-horizon and whole-episode figures of an ``evaluate generator`` JSON."""
    return {
        group: {key: figures[key] for key in _SCORE_KEYS if key in figures}
        for group, figures in evaluation.items()
        if group == "episode" or group.startswith("horizon_")
    }


def _generator_record(generator_run: Path) -> dict[str, Any]:
    """How the generator was trained: from its run folder, or from the card of the zoo entry
    it is (a generator shared with another task keeps its own training record)."""
    if (generator_run / CARD).is_file():
        source = json.loads((generator_run / CARD).read_text())
        kept = ("training_config", "steps", "keypoints")
        return {
            "dataset": source["dataset"],
            "dataset_build": source.get("dataset_build"),
            "simulator_versions": source.get("simulator_versions", []),
            "generator": {key: source["generator"].get(key) for key in kept},
        }
    trainer = json.loads((run_checkpoint(generator_run) / CHECKPOINT_MARKER).read_text())
    split = json.loads((generator_run / "split.json").read_text())
    keypoints = generator_run / "keypoints.json"
    return {
        "dataset": split["dataset"],
        "dataset_build": local_build_identity(split["dataset"]),
        "simulator_versions": split.get("trained_on_requirements", []),
        "generator": {
            "training_config": trainer["config"],
            "steps": trainer["step"],
            "keypoints": json.loads(keypoints.read_text()) if keypoints.is_file() else None,
        },
    }


def unseen_scores(evaluations: tuple[str | os.PathLike, ...]) -> dict[str, Any]:
    """``evaluate generator`` JSONs on episodes no model saw, as a card keeps them: by dataset."""
    unseen = {}
    for path in evaluations:
        figures = json.loads(Path(path).read_text())
        unseen[figures["dataset"]] = _scores(figures) | {"episodes": figures.get("episodes")}
    return unseen


def record_unseen_scores(task: str, evaluations: tuple[str | os.PathLike, ...]) -> ZooEntry:
    """Adds scores on unseen episodes (:func:`unseen_scores`) to the card of ``task``'s entry,
    atomically; scores on the same dataset are replaced."""
    found = entry(task)
    card = found.card
    card["generator"]["unseen"] = card["generator"].get("unseen", {}) | unseen_scores(evaluations)
    write_json(found.folder / CARD, card)
    return found


def card_from_runs(
    generator_run: str | os.PathLike,
    dynamics_run: str | os.PathLike,
    generator_evaluation: str | os.PathLike,
    unseen_evaluations: tuple[str | os.PathLike, ...] = (),
) -> dict[str, Any]:
    """What an entry's card records, read from the runs: the dataset and its build identity,
    its simulator versions, both models' training configs and held-out scores (the
    generator's from the JSON of ``s2p-gym evaluate generator``, full-frame and over the body
    region where it was scored, beside copying the previous real frame; a ``pose_maps``
    generator's keypoint fit too). ``unseen_evaluations``: more such JSONs, on episodes the
    models never saw (e.g. random-action and expert episodes built with another seed), kept
    by dataset. ``generator_run`` may be a zoo entry (a generator shared by two tasks)."""
    generator_run, dynamics_run = Path(generator_run), Path(dynamics_run)
    record = _generator_record(generator_run)
    evaluation = json.loads(Path(generator_evaluation).read_text())
    dynamics_split = json.loads((dynamics_run / "split.json").read_text())
    record["generator"] |= {
        "held_out": _scores(evaluation),
        "held_out_dataset": evaluation.get("dataset"),
        "held_out_episodes": evaluation.get("episodes"),
        "body_region": evaluation.get("body_region"),
        "unseen": unseen_scores(unseen_evaluations),
    }
    return record | {
        "dynamics": {
            "dataset": dynamics_split["dataset"],
            "dataset_build": local_build_identity(dynamics_split["dataset"]),
            "training_config": _dynamics_config(dynamics_run),
            "held_out": json.loads((dynamics_run / "evaluation.json").read_text()),
        },
    }


def local_build_identity(dataset: str) -> dict[str, Any] | None:
    """The build identity (:func:`~s2p_gym.data.build.build_identity`) of the local build of
    ``dataset``, which an export reads right after training; ``None`` if it is not built here
    or not an s2p dataset. Its ``dataset_id`` names the version whose bytes the build holds:
    a build made before its dataset's version bump (``-v0`` then, from a policy the table files
    under a later version) is recorded under that later version, and as ``recorded_as`` what
    its card calls it."""
    try:
        card = local_card(resolve_dataset_id(dataset, datasets_root()))
    except (FileNotFoundError, ValueError):
        return None
    if card is None:
        return None
    identity = build_identity(card)
    name, version = split_version(identity["dataset_id"])
    holds = version_of_card(card)
    if holds is not None and holds != version:
        identity["recorded_as"] = identity["dataset_id"]
        identity["dataset_id"] = f"{name}-v{holds}"
    return identity


def _dynamics_config(run: Path) -> dict[str, Any]:
    summary = run / "summary.json"
    return json.loads(summary.read_text()).get("config", {}) if summary.is_file() else {}
