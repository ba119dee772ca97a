"""Offline RL on real and synthetic pixel data: BC, IQL and CQL learners, their evaluation on
the real environments, the experiment runner of the paper's Table 1 and exports to other
libraries.

- :mod:`s2p_gym.offline.algorithms`: the learners (``update``/``act``/``save``);
- :mod:`s2p_gym.offline.train`: :func:`train` on any batch source, resumable;
- :mod:`s2p_gym.offline.experiment`: variants x seeds with a results table;
- :mod:`s2p_gym.offline.evaluation`, :mod:`s2p_gym.offline.adapters` (``.npz``, D4RL-named
  arrays, d3rlpy and torchrl).

The names below load on first use, so ``.adapters`` imports without torch. (``train`` is
not among them: it is also the submodule's name; use ``from s2p_gym.offline.train import
train``.)
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ALGORITHMS": "algorithms",
    "BC": "algorithms",
    "CQL": "algorithms",
    "IQL": "algorithms",
    "BCConfig": "algorithms",
    "CQLConfig": "algorithms",
    "IQLConfig": "algorithms",
    "LearnerConfig": "algorithms",
    "OfflineAlgorithm": "algorithms",
    "load_algorithm": "algorithms",
    "make_algorithm": "algorithms",
    "evaluate_policy": "evaluation",
    "OfflineTrainConfig": "train",
    "ExperimentConfig": "experiment",
    "run_experiment": "experiment",
    "to_npz": "adapters",
    "load_npz": "adapters",
    "to_d3rlpy": "adapters",
    "to_torchrl": "adapters",
    "d4rl_arrays": "adapters",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
