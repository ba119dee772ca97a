"""The pretrained zoo: trained generators and dynamics ensembles that ship with the package.

Each entry is a folder ``<task>/`` beside this module (a wheel carries them as package data)
holding ``generator.safetensors``/``.json``, ``dynamics.safetensors``/``.json`` (weights in
float16, statistics in float32; both load with the models' own ``load``) and ``card.json``:
the dataset and its simulator versions, the configs the models were trained with, their
held-out scores beside the copy-the-previous-frame baseline, and the command that exported
them. ``S2P_GYM_ZOO_PATH`` (folders separated by ``os.pathsep``) adds zoos of one's own, whose
entries take precedence.

    >>> from s2p_gym import zoo
    >>> zoo.entries()                        # {task: ZooEntry}
    >>> generator = zoo.entry("reacher-easy").load_generator()

``gym.make("S2P/ReacherEasy-Synthetic-v0")`` makes the synthetic env of an entry; ``s2p-gym zoo
list`` prints them, ``s2p-gym zoo export`` makes one from a generator and a dynamics run.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "ZOO_PATH_VARIABLE",
    "ZooEntry",
    "card_from_runs",
    "entries",
    "markdown_table",
    "entry",
    "export_entry",
    "folder_or_entry",
    "has_entry",
]

SHIPPED = Path(__file__).resolve().parent
ZOO_PATH_VARIABLE = "S2P_GYM_ZOO_PATH"
CARD = "card.json"
_GENERATOR_FILES = ("generator.safetensors", "generator.json")
_FILES = (*_GENERATOR_FILES, "dynamics.safetensors", "dynamics.json", CARD)
# A card key naming the sibling entry whose generator this entry uses (same body and camera,
# another task: walker-run draws with walker-walk's), so that a wheel carries it once.
SHARED_GENERATOR = "generator_of"


def _roots() -> list[Path]:
    """Where entries are looked for, in order of precedence."""
    extra = os.environ.get(ZOO_PATH_VARIABLE, "")
    return [Path(folder) for folder in extra.split(os.pathsep) if folder] + [SHIPPED]


@dataclass(frozen=True)
class ZooEntry:
    """One pretrained task: its folder and card."""

    task: str
    folder: Path

    @property
    def card(self) -> dict[str, Any]:
        return json.loads((self.folder / CARD).read_text())

    @property
    def generator_folder(self) -> Path:
        """The folder holding the generator's files: this entry's, or the sibling entry's it
        shares (``card["generator_of"]``)."""
        return _generator_folder(self.folder)

    def load_generator(self, device: str = "cpu"):
        """The :class:`~s2p_gym.models.generator.S2PGenerator`, float32, in eval mode."""
        from s2p_gym.models.generator import S2PGenerator

        return S2PGenerator.load(self.generator_folder, device=device)

    def load_dynamics(self, device: str = "cpu"):
        """The :class:`~s2p_gym.models.dynamics.DynamicsEnsemble`, float32, in eval mode."""
        from s2p_gym.models.dynamics import DynamicsEnsemble

        return DynamicsEnsemble.load(self.folder, device=device)

    @property
    def image_size(self) -> int:
        """Side of the frames the entry's generator draws."""
        generator = self.generator_folder / "generator.json"
        return json.loads(generator.read_text())["config"]["image_size"]

    @property
    def size_bytes(self) -> int:
        """Bytes of this entry's own files (a shared generator counts in its own entry)."""
        return sum(path.stat().st_size for name in _FILES if (path := self.folder / name).is_file())

    def data_drift(self) -> list[str]:
        """How the datasets the models were trained on differ from what ``s2p-gym datasets
        build`` makes today (another policy, seed, step count, size or simulator): one line per
        model whose recorded build differs or was not recorded; empty when both match."""
        from s2p_gym.data.build import default_build_identity

        card, problems = self.card, []
        recorded = {
            "generator": (card.get("dataset"), card.get("dataset_build")),
            "dynamics": (
                card.get("dynamics", {}).get("dataset"),
                card.get("dynamics", {}).get("dataset_build"),
            ),
        }
        for model, (dataset, build) in recorded.items():
            if build is None:
                problems.append(f"{model}: the build of {dataset or 'its dataset'} is unrecorded")
                continue
            today = default_build_identity(build["dataset_id"])
            differ = [key for key, value in today.items() if build.get(key) != value]
            if differ:
                problems.append(
                    f"{model}: {build['dataset_id']} builds today with other {', '.join(differ)}"
                )
        return problems


def _pair(figures: dict[str, float], who: str = "") -> str:
    """``PSNR / SSIM [body PSNR / body SSIM]`` of one model (``who=""``) or of copying the
    previous real frame (``who="copy_prev_"``)."""
    text = f"{figures[f'{who}psnr']:.2f} / {figures[f'{who}ssim']:.3f}"
    if f"{who}body_psnr" in figures:
        text += f" [{figures[f'{who}body_psnr']:.2f} / {figures[f'{who}body_ssim']:.3f}]"
    return text


def markdown_table(found: dict[str, ZooEntry]) -> str:
    """The zoo as a Markdown table: each entry's data, recipe, size, whole-episode PSNR / SSIM
    (full frame [body region]) on the held-out split and on every unseen set its card holds,
    each beside copying the previous real frame, and the dynamics' 1 / 5-step state errors in
    training-state stds beside "no change"."""
    lines = [
        "| task | generator data | steps | MB | episodes scored on | generator | copy previous "
        "real frame | dynamics 1 / 5 steps (no change) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task, entry in found.items():
        card = entry.card
        generator = card["generator"]
        horizons = card.get("dynamics", {}).get("held_out", {}).get("horizons", {})
        rmse = {
            who: " / ".join(
                f"{horizons[h][who]['state_rmse_standardised']:.3f}" for h in ("1", "5")
            )
            for who in ("model", "no_change")
            if all(h in horizons for h in ("1", "5"))
        }
        dynamics = f"{rmse['model']} ({rmse['no_change']})" if rmse else "-"
        scored = {f"{generator.get('held_out_dataset') or card['dataset']} (held out)": generator}
        scored |= {
            f"{name} (unseen)": figures for name, figures in generator.get("unseen", {}).items()
        }
        shared = f" (draws with {card[SHARED_GENERATOR]}'s)" if SHARED_GENERATOR in card else ""
        for row, (name, figures) in enumerate(scored.items()):
            episode = (
                figures["held_out"]["episode"] if "held_out" in figures else figures["episode"]
            )
            first = (
                f"{task} | {card['dataset']}{shared} | {generator['steps']} | "
                f"{entry.size_bytes / 1e6:.1f}"
                if row == 0
                else " | | |"
            )
            lines.append(
                f"| {first} | {name} | {_pair(episode)} | {_pair(episode, 'copy_prev_')} | "
                f"{dynamics if row == 0 else ''} |"
            )
    return "\n".join(lines)


def _generator_folder(folder: Path) -> Path:
    if (folder / _GENERATOR_FILES[0]).is_file():
        return folder
    shared = json.loads((folder / CARD).read_text()).get(SHARED_GENERATOR)
    return folder.parent / shared if shared else folder


def _is_entry(folder: Path) -> bool:
    own = [name for name in _FILES if name not in _GENERATOR_FILES]
    if not all((folder / name).is_file() for name in own):
        return False
    generator = _generator_folder(folder)
    return all((generator / name).is_file() for name in _GENERATOR_FILES)


def entries() -> dict[str, ZooEntry]:
    """Every entry found, by task (an entry of ``S2P_GYM_ZOO_PATH`` hides a shipped one)."""
    from s2p_gym.tasks import TASKS

    found: dict[str, ZooEntry] = {}
    for root in _roots():
        for task in TASKS:
            if task not in found and _is_entry(root / task):
                found[task] = ZooEntry(task, root / task)
    return found


def has_entry(task: str) -> bool:
    """Whether the zoo has ``task`` (a few file checks: the env registration asks at import)."""
    return any(_is_entry(root / task) for root in _roots())


def entry(task: str) -> ZooEntry:
    """The entry of ``task``.

    Raises:
        KeyError: naming the tasks the zoo has and how to use models of one's own.
    """
    found = entries()
    if task not in found:
        have = ", ".join(found) or "none"
        raise KeyError(
            f"The zoo has no models for {task!r} (it has: {have}). Train them "
            "(`s2p-gym train generator`, `s2p-gym train dynamics`) and pass their run folders "
            "as generator= and dynamics=, or export them with `s2p-gym zoo export` into a "
            f"folder listed in {ZOO_PATH_VARIABLE}."
        )
    return found[task]


def folder_or_entry(folder: str | None, task: str, flag: str) -> str:
    """``folder`` if given, else the zoo entry's folder of ``task`` (it holds both models).

    Raises:
        ValueError: the zoo has no such entry; the message names ``flag`` to pass instead.
    """
    if folder:
        return folder
    try:
        return str(entry(task).folder)
    except KeyError as error:
        raise ValueError(f"Pass {flag}: {error.args[0]}") from None


def _half_precision(module) -> dict:
    """The module's state dict with its parameters in float16 (buffers, such as the state
    statistics and spectral-norm vectors, stay float32: they are small and scale inputs)."""
    import torch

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
    from s2p_gym.checkpoint import save_tensors
    from s2p_gym.models.dynamics import DynamicsEnsemble
    from s2p_gym.models.generator import GeneratorConfig, S2PGenerator
    from s2p_gym.tasks import get_task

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
    for who in ("", "copy_prev_")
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
    from s2p_gym.training.generator import CHECKPOINT_MARKER, run_checkpoint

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
    from s2p_gym.io import write_json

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
    or not an s2p dataset."""
    from s2p_gym.data.build import build_identity, datasets_root, local_card
    from s2p_gym.data.minari_ids import resolve_dataset_id

    try:
        card = local_card(resolve_dataset_id(dataset, datasets_root()))
    except (FileNotFoundError, ValueError):
        return None
    return build_identity(card) if card is not None else None


def _dynamics_config(run: Path) -> dict[str, Any]:
    for name in ("summary.json", "train_summary.json"):  # the latter: runs of older versions
        if (run / name).is_file():
            return json.loads((run / name).read_text()).get("config", {})
    return {}
