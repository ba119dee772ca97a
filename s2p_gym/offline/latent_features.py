"""Encode once: every frame of a dataset as a pretrained representation's features, cached.

The offline learners of the paper's protocol train in the latent space of a pretrained model.
Two representations are selectable (:func:`load_representation` tells them by their files):

- the SLAC-style latent model (:mod:`s2p_gym.models.latent`, ``s2p-gym train latent``), the
  paper's: a frame's feature is the posterior mean given its episode's frames and actions so
  far (:meth:`LatentModel.filter`);
- the state encoder (:mod:`s2p_gym.models.state_encoder`, ``s2p-gym train state-encoder``):
  a frame's feature is the state it predicts from the frame and its predecessors (the
  loader's stack).

Both are deterministic, so the features are computed once per (model, dataset build) and
reused by every learner run of an experiment. Imagined episodes of an augmented dataset are
encoded the same way: each holds real context frames followed by the generator's, with the
actions between them.

The cache is one folder per pair, ``<cache>/<dataset name>/<model digest>-<build digest>/``
holding ``features.safetensors`` (``(F, D)`` float32, D the representation's
``config.latent_dim``, frames in the loader's order)
and ``features.json`` (what made it). The model digest is the SHA-256 of its weights file; the
build digest is that of the dataset's Minari metadata (id, episode and step counts, its
requirements with the simulator versions), so a rebuilt dataset or a retrained model never
reads stale features.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from s2p_gym.checkpoint import load_tensors, save_tensors
from s2p_gym.data.loader import OfflineData, build_identity, load_offline_data, open_dataset
from s2p_gym.devices import resolve_device
from s2p_gym.models.latent import LATENT_NAME, LatentModel
from s2p_gym.models.state_encoder import STATE_ENCODER_NAME, StateEncoder

__all__ = [
    "CACHE_VARIABLE",
    "LatentData",
    "LatentFeatures",
    "LatentPolicy",
    "StateEncoderPolicy",
    "acting_policy",
    "cached_features",
    "encode_episodes",
    "encode_stacks",
    "load_representation",
    "representation_identity",
    "representation_kind",
]

CACHE_VARIABLE = "S2P_GYM_FEATURE_CACHE"
"""Environment variable naming the cache folder (default ``~/.cache/s2p_gym/features``)."""
_NAME = "features"
_EPISODES_PER_BATCH = 16
_STACKS_PER_BATCH = 256

Representation = LatentModel | StateEncoder
"""What the learners can train in on pixels: the latent model or the state encoder."""


@dataclass
class LatentFeatures:
    """Per-frame features of a dataset: ``features (F, latent_dim)`` in the order of
    :class:`~s2p_gym.data.loader.OfflineData`'s frames, and the cache folder they came from."""

    features: np.ndarray
    folder: Path | None = None

    def transitions(self, data: OfflineData) -> tuple[np.ndarray, np.ndarray]:
        """The features of each transition's observation and next observation."""
        return self.features[data.obs_index], self.features[data.next_obs_index]


class LatentData:
    """The transitions of an :class:`~s2p_gym.data.loader.OfflineData` with every frame seen
    through its latent feature: the batch source of a latent-space learner. Batches hold
    ``latent``/``next_latent`` ``(B, D)`` float32 where pixel batches hold ``pixels``, and
    the rest of :meth:`OfflineData.batch`'s entries; two of them (real and augmented) mix in
    a :class:`~s2p_gym.data.mixing.MixedSampler` like pixel data. The features already carry
    the frame's history (the latent model's filter, the state encoder's stack), so
    ``frame_stack`` is ignored."""

    frames_chw = None  # no pixels: what MixedSampler checks before mixing two sources

    def __init__(self, data: OfflineData, features: LatentFeatures | np.ndarray) -> None:
        features = features.features if isinstance(features, LatentFeatures) else features
        if len(features) != len(data.episode_start):
            raise ValueError(
                f"{len(features)} features for {len(data.episode_start)} frames: encode this "
                "very dataset (cached_features)."
            )
        # The frames are not read again: dropping them frees an augmented dataset's gigabytes.
        self.data = dataclasses.replace(data, frames_chw=None)
        self.features = np.asarray(features, np.float32)

    def __len__(self) -> int:
        return len(self.data)

    @property
    def states(self) -> np.ndarray:
        return self.data.states

    @property
    def synthetic(self) -> np.ndarray | None:
        return self.data.synthetic

    def batch(self, index: np.ndarray, frame_stack: int = 1) -> dict[str, np.ndarray]:
        """The transitions at ``index``."""
        frame = self.data.obs_index[index]
        return {
            "latent": self.features[frame],
            "next_latent": self.features[frame + 1],
            "state": self.data.states[frame],
            "next_state": self.data.states[frame + 1],
            "action": self.data.actions[index],
            "reward": self.data.rewards[index],
            "terminal": self.data.terminals[index],
            "timeout": self.data.timeouts[index],
        }

    def sample(
        self, batch_size: int, rng: np.random.Generator, frame_stack: int = 1
    ) -> dict[str, np.ndarray]:
        """A uniform batch of transitions."""
        return self.batch(rng.integers(0, len(self), batch_size), frame_stack)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def build_digest(dataset) -> str:
    """SHA-256 of :func:`~s2p_gym.data.loader.build_identity` (a Minari dataset object)."""
    identity = build_identity(dataset)
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def _check_frames(data: OfflineData, size: int, reader: str) -> None:
    """Raises unless ``data`` holds frames of ``size`` px, the size ``reader`` was trained on."""
    if data.frames_chw is None:
        raise ValueError(f"The dataset stores states only; {reader} reads pixels.")
    if data.frames_chw.shape[-1] != size:
        raise ValueError(
            f"{reader.capitalize()} reads {size} px frames, the dataset's are "
            f"{data.frames_chw.shape[-1]} px; pass data.resized({size})."
        )


def encode_episodes(model, data: OfflineData, progress: bool = True) -> np.ndarray:
    """Filters every episode of ``data`` through ``model`` (a :class:`LatentModel`);
    ``(F, latent_dim)`` float32. Episodes are batched by length."""
    _check_frames(data, model.config.image_size, "the latent model")
    transition = np.full(len(data.episode_start), -1, np.int64)
    transition[data.obs_index] = np.arange(len(data.obs_index))
    starts, lengths = np.unique(data.episode_start, return_counts=True)
    features = np.empty((len(data.episode_start), model.config.latent_dim), np.float32)
    device = next(model.parameters()).device
    order = np.argsort(lengths, kind="stable")
    bar = tqdm(total=len(starts), desc="encoding episodes", unit="episode", disable=not progress)
    with torch.no_grad():
        for length in np.unique(lengths[order]):
            same = starts[lengths == length]
            for batch in np.array_split(same, max(1, len(same) // _EPISODES_PER_BATCH)):
                frames = batch[:, None] + np.arange(length)[None, :]
                images = torch.from_numpy(data.frames_chw[frames]).to(device).float()
                images = images / 127.5 - 1.0
                actions = data.actions[transition[frames[:, :-1]]] if length > 1 else None
                if actions is None:
                    actions = np.zeros((len(batch), 0, data.actions.shape[1]), np.float32)
                latent = model.filter(images, torch.from_numpy(actions).to(device))
                features[frames.reshape(-1)] = latent.reshape(-1, latent.shape[-1]).cpu().numpy()
                bar.update(len(batch))
    bar.close()
    return features


def _weights_file(model_dir: Path) -> Path:
    """The weights of the representation saved in ``model_dir``; refuses a folder with
    neither kind (or both)."""
    found = [
        model_dir / f"{name}.safetensors"
        for name in (LATENT_NAME, STATE_ENCODER_NAME)
        if (model_dir / f"{name}.json").is_file()
    ]
    if len(found) != 1:
        what = "both a latent model and a state encoder" if found else "no model"
        raise ValueError(
            f"{model_dir} holds {what}: pass the run folder of `s2p-gym train latent` "
            "(latent.safetensors) or of `s2p-gym train state-encoder` (state_encoder.safetensors)."
        )
    return found[0]


def representation_kind(model_dir: str | os.PathLike) -> str:
    """``"latent model"`` or ``"state encoder"``: what ``model_dir`` holds."""
    is_encoder = _weights_file(Path(model_dir)).name.startswith(STATE_ENCODER_NAME)
    return "state encoder" if is_encoder else "latent model"


def representation_identity(model_dir: str | os.PathLike) -> dict[str, str]:
    """What ``model_dir`` holds and the SHA-256 of its weights: an experiment records it, so
    that no seed of it trains on another model saved under the same folder."""
    return {
        "kind": representation_kind(model_dir),
        "sha256": _sha256(_weights_file(Path(model_dir))),
    }


def load_representation(
    model_dir: str | os.PathLike, device: str | torch.device = "cpu"
) -> Representation:
    """The latent model or state encoder saved in ``model_dir``, on ``device``, in eval mode."""
    if representation_kind(model_dir) == "state encoder":
        return StateEncoder.load(model_dir, device)
    return LatentModel.load(model_dir, device)


def encode_stacks(encoder: StateEncoder, data: OfflineData, progress: bool = True) -> np.ndarray:
    """Every frame of ``data`` through ``encoder``: its stack (the frame and its
    predecessors, as the loader stacks them) to the predicted state; ``(F, latent_dim)``
    float32."""
    _check_frames(data, encoder.config.image_size, "the state encoder")
    frames = np.arange(len(data.episode_start))
    features = np.empty((len(frames), encoder.config.latent_dim), np.float32)
    chunks = np.array_split(frames, max(1, -(-len(frames) // _STACKS_PER_BATCH)))
    with torch.no_grad():
        for chunk in tqdm(chunks, desc="encoding frames", unit="batch", disable=not progress):
            stacks = data.stack_frames(chunk, encoder.config.frame_stack)
            features[chunk] = encoder.encode(stacks).cpu().numpy()
    return features


def _cache_root() -> Path:
    default = Path.home() / ".cache" / "s2p_gym" / "features"
    return Path(os.environ.get(CACHE_VARIABLE, default))


def cached_features(
    model_dir: str | os.PathLike,
    dataset_id: str,
    cache: str | os.PathLike | None = None,
    device: str | torch.device = "auto",
) -> LatentFeatures:
    """The features of ``dataset_id`` (an id or a dataset folder) under the representation
    saved in ``model_dir`` (:func:`load_representation`): read from the cache when this
    (model, build) pair was encoded before, else encoded on ``device``
    (:func:`~s2p_gym.devices.resolve_device`) and cached."""
    model_dir = Path(model_dir)
    model_digest = _sha256(_weights_file(model_dir))
    dataset = open_dataset(dataset_id)
    build = build_digest(dataset)
    name = dataset.storage.metadata.get("dataset_id", dataset_id).replace("/", "_")
    root = Path(cache) if cache is not None else _cache_root()
    folder = root / name / f"{model_digest[:16]}-{build[:16]}"
    if (folder / f"{_NAME}.json").is_file():
        tensors, _ = load_tensors(folder, _NAME)
        return LatentFeatures(tensors["features"].numpy(), folder)
    model = load_representation(model_dir, device=resolve_device(device))
    data = load_offline_data(dataset).resized(model.config.image_size)
    encode = encode_stacks if isinstance(model, StateEncoder) else encode_episodes
    features = encode(model, data)
    meta = {
        "dataset": dataset_id,
        "model": str(model_dir),
        "representation": type(model).__name__,
        "model_sha256": model_digest,
        "build_sha256": build,
        "frames": len(features),
        "latent_dim": int(features.shape[1]),
    }
    save_tensors(folder, _NAME, {"features": torch.from_numpy(features)}, meta)
    return LatentFeatures(features, folder)


class LatentPolicy:
    """A learner on latent features acting in the real env: each frame is filtered online
    (:meth:`LatentModel.filter_step`, with the action the policy took before it), the same
    features :func:`encode_episodes` caches for the data. ``act`` takes one-frame stacks
    ``(3, S, S)`` uint8 (``evaluate_policy(..., frame_stack=1)``); ``reset`` starts an
    episode."""

    def __init__(self, model, learner) -> None:
        if learner.obs_shape != (model.config.latent_dim,):
            raise ValueError(
                f"The learner reads observations {learner.obs_shape}; the latent model gives "
                f"({model.config.latent_dim},)."
            )
        self.model, self.learner = model.eval(), learner
        self.device = next(model.parameters()).device
        self.reset()

    def reset(self) -> None:
        """Forgets the episode: the next frame is a first frame."""
        self._latent: torch.Tensor | None = None
        self._action: torch.Tensor | None = None

    @torch.no_grad()
    def latent(self, frame: np.ndarray) -> np.ndarray:
        """Filters the next frame ``(3, S, S)`` uint8 of the episode; its feature ``(D,)``."""
        image = torch.from_numpy(np.ascontiguousarray(frame)).to(self.device).float()
        image = image[None] / 127.5 - 1.0
        self._latent = self.model.filter_step(image, self._latent, self._action)
        return self._latent[0].cpu().numpy()

    def act(self, stack: np.ndarray) -> np.ndarray:
        """The learner's deterministic action for the newest frame of ``stack``."""
        action = self.learner.act(self.latent(np.asarray(stack)[-3:]))
        self._action = torch.from_numpy(np.asarray(action, np.float32)[None]).to(self.device)
        return action


class StateEncoderPolicy:
    """A learner on a state encoder's features acting in the real env: each stack of the
    encoder's ``frame_stack`` frames ``(3k, S, S)`` uint8 is encoded, the same features
    :func:`encode_stacks` caches for the data (``evaluate_policy(..., frame_stack=k)``)."""

    def __init__(self, encoder: StateEncoder, learner) -> None:
        if learner.obs_shape != (encoder.config.latent_dim,):
            raise ValueError(
                f"The learner reads observations {learner.obs_shape}; the state encoder gives "
                f"({encoder.config.latent_dim},)."
            )
        self.encoder, self.learner = encoder.eval(), learner

    @torch.no_grad()
    def act(self, stack: np.ndarray) -> np.ndarray:
        """The learner's deterministic action for the state read from ``stack``."""
        feature = self.encoder.encode(np.ascontiguousarray(stack)[None])[0]
        return self.learner.act(feature.cpu().numpy())


def acting_policy(model: Representation, learner) -> tuple[LatentPolicy | StateEncoderPolicy, int]:
    """The policy acting through ``model``'s features in the real env, and the frames per
    stack it reads."""
    if isinstance(model, StateEncoder):
        return StateEncoderPolicy(model, learner), model.config.frame_stack
    return LatentPolicy(model, learner), 1
