"""Fitting the generator's keypoint network: ``state -> body capsules`` from physics states.

The targets are exact (:func:`s2p_gym.envs.body_geometry.body_segments`: forward kinematics
and the camera's projection of every stored physics state), so this is plain regression: a
mean squared error on the end points, Adam, a few thousand steps, well under a minute on a
CPU core. The held-out figure is the mean distance between predicted and true end points in
pixels of the generator's frames, over the frames of the held-out episodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from s2p_gym.data.loader import OfflineData
from s2p_gym.envs.body_geometry import body_segments, env_for_dataset, moving_geoms
from s2p_gym.models.pose import KeypointNet

__all__ = ["KeypointFit", "body_geom_count", "fit_keypoints"]

BATCH_SIZE = 512
"""Frames per step."""
LEARNING_RATE = 1e-3
"""Adam's learning rate, decayed linearly to 0 over the fit."""


@dataclass
class KeypointFit:
    """A fitted :class:`KeypointNet` and its figures (``report``, for ``keypoints.json``)."""

    model: KeypointNet
    report: dict


def body_geom_count(dataset: str) -> int:
    """How many moving geoms (body maps) the task of ``dataset`` has."""
    env = env_for_dataset(dataset)
    try:
        return len(moving_geoms(env))
    finally:
        env.close()


def fit_keypoints(
    data: OfflineData,
    dataset: str,
    train_frames: np.ndarray,
    holdout_frames: np.ndarray,
    image_size: int,
    seed: int,
    device: torch.device,
    steps: int = 4000,
) -> KeypointFit:
    """Fits a :class:`KeypointNet` on ``train_frames`` of ``data`` (read ``with_physics``) in
    ``steps`` Adam steps and scores it on ``holdout_frames``."""
    if data.physics is None or data.scene is None:
        raise ValueError("pose_maps needs the dataset's physics states: load it with_physics.")
    env = env_for_dataset(dataset)
    try:
        segments = body_segments(env, data.physics, data.scene, progress=True)
    finally:
        env.close()
    targets = torch.from_numpy(segments.keypoints).to(device)
    states = torch.from_numpy(data.states).to(device)
    train_states = data.states[train_frames]
    model = KeypointNet(data.states.shape[1], len(segments.names)).to(device)
    model.normalizer.set_statistics(train_states.mean(axis=0), train_states.std(axis=0))
    model.set_radius(np.median(segments.radius[train_frames], axis=0))
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.Adam(model.mlp.parameters(), LEARNING_RATE)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 1.0 - step / steps)
    train_index = torch.from_numpy(train_frames).to(device)
    progress = tqdm(range(steps), desc="fitting keypoints", unit="step")
    for step in progress:
        pick = train_index[torch.randint(len(train_index), (BATCH_SIZE,), generator=generator)]
        loss = ((model(states[pick]).reshape(BATCH_SIZE, -1) - targets[pick]) ** 2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        if step % 100 == 0:
            progress.set_postfix(loss=f"{loss.item():.2e}")
    model.eval()
    report = {
        "geoms": list(segments.names),
        "radius_px": (model.radius.cpu().numpy() * image_size / 2).round(3).tolist(),
        "steps": steps,
        "train_frames": len(train_frames),
        "holdout_frames": len(holdout_frames),
        **_pixel_errors(model, states, targets, train_frames, image_size, "train"),
        **_pixel_errors(model, states, targets, holdout_frames, image_size, "holdout"),
    }
    return KeypointFit(model.requires_grad_(False), report)


def _pixel_errors(model, states, targets, frames: np.ndarray, image_size: int, name: str) -> dict:
    """Mean, 95th-percentile and max distance (px at ``image_size``) of predicted end points."""
    with torch.no_grad():
        index = torch.from_numpy(frames).to(states.device)
        predicted = model(states[index]).reshape(len(frames), -1, 2)
        truth = targets[index].reshape(len(frames), -1, 2)
        distance = ((predicted - truth).norm(dim=-1) * image_size / 2).cpu().numpy()
    return {
        f"{name}_error_px_mean": round(float(distance.mean()), 4),
        f"{name}_error_px_p95": round(float(np.percentile(distance, 95)), 4),
        f"{name}_error_px_max": round(float(distance.max()), 4),
    }
