"""Behaviour policies of the datasets: random, expert and mixed (the replay-buffer stand-in).

A policy folder is what ``s2p-gym train sac`` leaves in ``<out>/policy`` (and what ships, as
package data, in ``s2p_gym/policies/shipped/<task>``): ``expert.*``, ``snapshot_<step>.*`` and
``card.json``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from s2p_gym.io import weights_sha256

KINDS = ("random", "mixed", "expert")

# Package data (pyproject.toml), so that an installed wheel builds expert and mixed datasets too.
SHIPPED_POLICIES = Path(__file__).resolve().parents[1] / "policies" / "shipped"

Policy = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def policy_folder(task: str, policies_root: str | Path | None = None) -> Path:
    """The folder holding ``task``'s trained policies, with a clear error when it is missing."""
    root = Path(policies_root) if policies_root is not None else SHIPPED_POLICIES
    folder = root / task
    if not (folder / "card.json").is_file():
        raise FileNotFoundError(
            f"No trained behaviour policy for {task!r} in {folder} (expected card.json, "
            f"expert.safetensors and snapshot_*.safetensors). Train one with "
            f"`s2p-gym train sac --task {task} --out runs/sac/{task}`, export it with "
            f"`s2p-gym export-policy runs/sac/{task} policies/{task}` and pass "
            "--policies policies."
        )
    return folder


def uniform_random_policy(action_dim: int) -> Policy:
    """Uniform actions in ``[-1, 1]``."""
    return lambda state, rng: rng.uniform(-1.0, 1.0, action_dim).astype(np.float32)


def actor_policy(path_stem: Path) -> Policy:
    """The stochastic SAC actor stored at ``path_stem`` (``.../expert``); takes one state
    ``(ns,)`` or a batch ``(B, ns)``."""
    import torch

    from s2p_gym.models.actor_critic import load_actor

    actor, _ = load_actor(path_stem)

    def act(state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        with torch.no_grad():
            mean, log_std = actor(torch.as_tensor(state, dtype=torch.float32))
        # The exploration noise comes from the episode's numpy rng, so an episode is a
        # function of its seed alone (not of torch's global generator or the worker).
        noise = rng.standard_normal(mean.shape).astype(np.float32)
        return np.tanh(mean.numpy() + log_std.exp().numpy() * noise)

    return act


def snapshot_weights(snapshot_steps: list[int], learning_starts: int, total_steps: int):
    """The share of the final replay buffer that each behaviour policy filled.

    The buffer of a run holds every step; steps ``[0, learning_starts)`` were uniform random,
    and from then on the policy of step t is approximated by the latest snapshot at or before t
    (the first snapshot before it exists). Returns ``(random_share, snapshot_shares)``.
    """
    boundaries = [learning_starts] + [max(s, learning_starts) for s in snapshot_steps[1:]]
    boundaries.append(total_steps)
    shares = np.diff(np.asarray(boundaries, dtype=np.float64)).clip(min=0) / total_steps
    return learning_starts / total_steps, shares


def mixed_components(folder: Path) -> tuple[list[str | None], np.ndarray]:
    """The behaviour policies of a mixed dataset and the probability of each.

    Entry ``None`` is the uniform random policy of the warm-up steps; the others are the
    snapshot stems. The probabilities are each policy's share of the training run's replay
    buffer (:func:`snapshot_weights`).
    """
    card = json.loads((folder / "card.json").read_text())
    steps = card["snapshot_steps"]
    random_share, shares = snapshot_weights(steps, card["learning_starts"], card["total_steps"])
    names: list[str | None] = [None] + [f"snapshot_{step:07d}" for step in steps]
    weights = np.concatenate([[random_share], shares])
    return names, weights / weights.sum()


def policy_identity(folder: Path) -> dict:
    """What a dataset card records of the policies it was sampled from: the training run's
    steps and expert return (from the folder's ``card.json``) and one SHA-256 over the weight
    files, so that two builds of one id can be told apart when the shipped policies change."""
    card = json.loads((folder / "card.json").read_text())
    return {
        "total_steps": card.get("total_steps"),
        "expert_return_mean": card.get("expert_return_mean"),
        "weights_sha256": weights_sha256(folder),
    }
