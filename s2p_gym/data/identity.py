"""What made a dataset's bytes, read from its card: the identity an experiment records for
each dataset its learners read, so that a seed added later, on another machine, is refused
when its data is not the data the earlier seeds saw (a model retrained under the same folder,
a source rebuilt from another policy) instead of being averaged with them.

A build is named by :func:`~s2p_gym.data.build.build_identity` (the behaviour policies'
weights, the seed, the step count, the simulator versions). An augmentation (``s2p-gym
augment``, whose card has ``kind`` ``"s2p"``) is named by its source, its recipe and its
models' weight hashes; not by the folders the models were read from, nor by timings, so that
the same models under another path give the same identity.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from s2p_gym.data.build import build_identity, datasets_root
from s2p_gym.data.ids import CARD_FILE
from s2p_gym.data.minari_ids import resolve_dataset_id

__all__ = ["data_identity"]

_NOT_RECIPE = frozenset(
    {"force", "name", "generator", "dynamics", "policy", "compute", "workers", "parallel"}
)
"""Augmentation settings that do not decide the bytes (``force``, ``name``: the output id is
recorded whole), that name a model by its path (the weight hashes stand for those), or that
say where it ran (the card's resolved ``compute`` stands for the device and precision; of the
workers and executor only whether the work was split changes the bytes)."""


def data_identity(dataset: str | os.PathLike, root: Path | None = None) -> dict | None:
    """The identity of ``dataset``: an id (version-less: the newest local build under
    ``root``, default Minari's) or a dataset folder. ``None`` where no card is found (a
    dataset of another library, one not built here)."""
    folder = Path(dataset)
    if not (folder / CARD_FILE).is_file():
        root = root or datasets_root()
        try:
            folder = root / resolve_dataset_id(str(dataset), root)
        except FileNotFoundError:
            return None
    if not (folder / CARD_FILE).is_file():
        return None
    card = json.loads((folder / CARD_FILE).read_text())
    if card.get("kind") != "s2p":
        return build_identity(card)
    config = card["config"]
    compute = {key: value for key, value in card.get("compute", {}).items() if key != "threads"}
    split = config["workers"] > 1 or config["parallel"]["executor"] != "local"
    return {
        "dataset_id": card["dataset_id"],
        "source_dataset": card["source_dataset"],
        "synthetic_transitions": card["synthetic_transitions"],
        "recipe": {k: v for k, v in config.items() if k not in _NOT_RECIPE} | {"split": split},
        "compute": compute,
        # None for a card written before augmentations recorded their models
        "models": card.get("models"),
    }
