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
list`` prints them, ``s2p-gym zoo export`` makes one from a generator and a dynamics run
(:mod:`s2p_gym.zoo.export`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from s2p_gym.tasks import TASKS

__all__ = [
    "ZOO_PATH_VARIABLE",
    "ZooEntry",
    "entries",
    "markdown_table",
    "entry",
    "folder_or_entry",
    "generator_scores",
    "has_entry",
    "score_pair",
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

    def dataset_id(self, model: str = "generator") -> str:
        """The id of the dataset ``model`` (generator, dynamics) was trained on: versioned
        where the card records its build, else as the card names it."""
        card = self.card
        record = card if model == "generator" else card.get(model, {})
        build = record.get("dataset_build")
        return build["dataset_id"] if build else record.get("dataset") or card["dataset"]

    def data_drift(self) -> list[str]:
        """How the datasets the models were trained on differ from what ``s2p-gym datasets
        build`` makes today: an old version of the dataset (:mod:`s2p_gym.data.versions`:
        another behaviour policy), or the current version with another seed, step count, size
        or simulator. One line per model whose recorded build differs or was not recorded;
        empty when both match."""
        from s2p_gym.data.build import default_build_identity

        card, problems = self.card, []
        recorded = {
            "generator": (card.get("dataset"), card.get("dataset_build")),
            "dynamics": (
                card.get("dynamics", {}).get("dataset"),
                card.get("dynamics", {}).get("dataset_build"),
            ),
        }
        today_by_id: dict[str, dict] = {}  # both models often share one dataset
        for model, (dataset, build) in recorded.items():
            if build is None:
                problems.append(f"{model}: the build of {dataset or 'its dataset'} is unrecorded")
                continue
            build = _with_version_held(build)
            if build["dataset_id"] not in today_by_id:
                today_by_id[build["dataset_id"]] = default_build_identity(build["dataset_id"])
            today = today_by_id[build["dataset_id"]]
            if today["dataset_id"] != build["dataset_id"]:
                problems.append(
                    f"{model}: trained on {build['dataset_id']}, {_version_note(build)}; "
                    f"today's build is {today['dataset_id']}"
                )
                continue
            differ = [key for key, value in today.items() if build.get(key) != value]
            if differ:
                problems.append(
                    f"{model}: {build['dataset_id']} builds today with other {', '.join(differ)}"
                )
        return problems


def _with_version_held(build: dict[str, Any]) -> dict[str, Any]:
    """``build`` with the ``dataset_id`` of the version its policy hash belongs to: an
    identity recorded before its dataset's version bump calls a later version's bytes
    ``-v0``."""
    from s2p_gym.data.ids import split_version
    from s2p_gym.data.versions import version_of_build

    name, version = split_version(build["dataset_id"])
    holds = version_of_build(build["dataset_id"], build.get("policy_sha256"))
    if holds is None or holds == version:
        return build
    return build | {"dataset_id": f"{name}-v{holds}"}


def _version_note(build: dict[str, Any]) -> str:
    """What the recorded build's version was (:mod:`s2p_gym.data.versions`), for the drift
    line of a build that is not today's version."""
    from s2p_gym.data.versions import UnbuildableVersionError, current_version, find_version

    try:
        recorded = find_version(build["dataset_id"])
        current = current_version(build["dataset_id"])
    except (ValueError, UnbuildableVersionError):
        return "a version the table of dataset versions does not have"
    age = "an old version" if recorded.version < current else "another version"
    return f"{age} (behaviour policy: {recorded.policy})"


def score_pair(figures: dict[str, float], who: str = "") -> str:
    """``PSNR / SSIM [body PSNR / body SSIM]`` of one model (``who=""``), of copying the
    previous real frame (``who="copy_prev_"``) or of the model with the camera tracked from the
    states (``who="tracked_"``)."""
    text = f"{figures[f'{who}psnr']:.2f} / {figures[f'{who}ssim']:.3f}"
    if f"{who}body_psnr" in figures:
        text += f" [{figures[f'{who}body_psnr']:.2f} / {figures[f'{who}body_ssim']:.3f}]"
    return text


def generator_scores(figures: dict[str, float]) -> str:
    """The model's :func:`score_pair`; for a generator with floor maps, also the figures
    with the camera tracked from the states, which is how the synthetic env draws a whole
    episode (the first figures place the camera where the stored physics had it)."""
    text = score_pair(figures)
    if "tracked_psnr" in figures:
        text += f"; camera tracked from the states {score_pair(figures, 'tracked_')}"
    return text


def markdown_table(found: dict[str, ZooEntry]) -> str:
    """The zoo as a Markdown table: each entry's data (versioned where recorded), recipe,
    size, whole-episode PSNR / SSIM (full frame [body region]) on the held-out split and on
    every unseen set its card holds, each beside copying the previous real frame, and the
    dynamics' 1 / 5-step state errors in training-state stds beside "no change"."""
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
                f"{task} | {entry.dataset_id()}{shared} | {generator['steps']} | "
                f"{entry.size_bytes / 1e6:.1f}"
                if row == 0
                else " | | |"
            )
            lines.append(
                f"| {first} | {name} | {generator_scores(episode)} | "
                f"{score_pair(episode, 'copy_prev_')} | "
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
