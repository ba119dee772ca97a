"""Where the moving bodies of a task are in its frames, from the physics state.

Two views of the same geometry, both computed from a stored ``info["physics"]`` (and
``info["scene"]``) with the env's own camera:

- **segments**: each moving geom drawn as a capsule, its axis's two end points projected to
  pixel coordinates and its radius in pixels. A capsule or cylinder is its own axis; a sphere
  is a capsule of length 0; a box is the capsule along its longest side. These are the targets
  the generator's keypoint network learns from states (:mod:`s2p_gym.models.pose`).
- **masks**: the pixels MuJoCo's segmentation rendering assigns to those geoms, exactly, for
  scoring generated frames over the agent alone (``s2p-gym evaluate generator``).

The moving geoms are those of every body but the world, plus world geoms the task moves at
reset (its ``scene_fields``, e.g. reacher's target): the floor, walls and static parts of the
arena are left out, since ``I_{t-1}`` already shows them.

Pixel coordinates are normalised to ``[-1, 1]`` over the frame, ``(x, y)`` = (column, row),
``-1`` at the outer edge of the first pixel, so they mean the same at every image size.
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control.mujoco import Camera
from tqdm import tqdm

from s2p_gym.data.ids import DatasetId
from s2p_gym.envs.pixel_env import S2PPixelEnv

__all__ = [
    "BodySegments",
    "body_masks",
    "body_segments",
    "env_for_dataset",
    "moving_geoms",
]

# Plain ints: MuJoCo's enum members do not compare equal to the numpy ints of model arrays.
_CAPSULE_LIKE = (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER))
_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_BOX_LIKE = (int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_ELLIPSOID))
_PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
_GEOM_OBJECT = int(mujoco.mjtObj.mjOBJ_GEOM)


def env_for_dataset(dataset: str, image_size: int = 64):
    """A state-only env of the task of the s2p dataset id ``dataset`` (rendering, when asked,
    at ``image_size``): its model and camera locate the bodies in the dataset's frames."""
    try:
        task = DatasetId.from_id_or_folder(dataset).task
    except ValueError as error:
        raise ValueError(
            "Locating the bodies needs the task's simulator, so an s2p dataset id; "
            f"{dataset!r} is not one ({error})."
        ) from None
    return S2PPixelEnv(task, image_size=image_size, obs_type="state")


def moving_geoms(env) -> np.ndarray:
    """Ids of the geoms of ``env`` (an :class:`~s2p_gym.envs.pixel_env.S2PPixelEnv`) that
    move: every geom of a body other than the world, and the world geoms the task's
    ``scene_fields`` set at reset. Planes never count (they are floors)."""
    model = env.physics.model
    scene_geoms = {name for field, name, _ in env.spec_row.scene_fields if field.startswith("geom")}
    ids = []
    for geom in range(model.ngeom):
        if int(model.geom_type[geom]) == _PLANE:
            continue
        if model.geom_bodyid[geom] != 0 or model.id2name(geom, "geom") in scene_geoms:
            ids.append(geom)
    if not ids:
        raise ValueError(f"{env.spec_row.name} has no moving geoms to locate.")
    return np.asarray(ids, dtype=np.int64)


def _capsule_axes(model, data, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World end points ``(K, 2, 3)`` of each geom's capsule axis and its radius ``(K,)``."""
    centres = data.geom_xpos[geoms]
    frames = data.geom_xmat[geoms].reshape(-1, 3, 3)  # columns: the geom's local axes
    ends, radii = np.empty((len(geoms), 2, 3)), np.empty(len(geoms))
    for k, geom in enumerate(geoms):
        size, kind = model.geom_size[geom], int(model.geom_type[geom])
        if kind in _CAPSULE_LIKE:
            axis, half_length, radius = frames[k][:, 2], size[1], size[0]
        elif kind == _SPHERE:
            axis, half_length, radius = frames[k][:, 2], 0.0, size[0]
        elif kind in _BOX_LIKE:
            longest, middle = np.argsort(size)[::-1][:2]
            radius = size[middle]
            axis, half_length = frames[k][:, longest], max(size[longest] - radius, 0.0)
        else:  # meshes and others: a ball of the bounding radius
            axis, half_length, radius = frames[k][:, 2], 0.0, model.geom_rbound[geom]
        ends[k, 0] = centres[k] - half_length * axis
        ends[k, 1] = centres[k] + half_length * axis
        radii[k] = radius
    return ends, radii


def _project(physics, camera_id: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of world ``points (..., 3)`` through MuJoCo camera ``camera_id``:
    normalised image coordinates ``(..., 2)`` (see the module docstring) and depths ``(...)``.

    MuJoCo cameras look along their local -z with +y up; the vertical field of view is
    ``cam_fovy`` and pixels are square, so ``x_ndc = f x_c / depth``, ``y_ndc = -f y_c / depth``
    with ``f = 1 / tan(fovy / 2)``.
    """
    position = physics.data.cam_xpos[camera_id]
    rotation = physics.data.cam_xmat[camera_id].reshape(3, 3)  # columns: camera axes in world
    focal = 1.0 / np.tan(np.deg2rad(physics.model.cam_fovy[camera_id]) / 2.0)
    local = (points - position) @ rotation
    depth = -local[..., 2]
    safe = np.where(np.abs(depth) < 1e-9, 1e-9, depth)
    xy = np.stack([focal * local[..., 0] / safe, -focal * local[..., 1] / safe], axis=-1)
    return xy, depth


class BodySegments:
    """The capsules of :func:`body_segments`: ``ends (F, K, 2, 2)`` normalised pixel
    coordinates of both ends of each geom's axis per frame, ``radius (F, K)`` normalised
    radii (a pixel is ``2 / image_size``), and the geoms' ``names``."""

    def __init__(self, ends: np.ndarray, radius: np.ndarray, names: tuple[str, ...]) -> None:
        self.ends, self.radius, self.names = ends, radius, names

    @property
    def keypoints(self) -> np.ndarray:
        """``(F, 4K)``: every end point's ``(x, y)``, the keypoint network's regression target."""
        return self.ends.reshape(len(self.ends), -1)


def body_segments(
    env, physics_states: np.ndarray, scenes: np.ndarray, progress: bool = False
) -> BodySegments:
    """The moving geoms' capsules in the frames of the stored ``physics_states (F, P)`` and
    ``scenes (F, S)``, seen from ``env``'s camera."""
    geoms = moving_geoms(env)
    physics, camera = env.physics, env.camera_id
    frames = len(physics_states)
    ends = np.empty((frames, len(geoms), 2, 2), np.float32)
    radius = np.empty((frames, len(geoms)), np.float32)
    focal = 1.0 / np.tan(np.deg2rad(physics.model.cam_fovy[camera]) / 2.0)
    for index in tqdm(range(frames), desc="locating bodies", unit="frame", disable=not progress):
        with env.at_physics_state(physics_states[index], scenes[index]):
            world_ends, world_radius = _capsule_axes(physics.model, physics.data, geoms)
            xy, depth = _project(physics, camera, world_ends)
        ends[index] = xy
        # The radius at the depth of the capsule's centre; clamped behind the camera.
        radius[index] = focal * world_radius / np.maximum(depth.mean(axis=1), 1e-6)
    names = tuple(physics.model.id2name(int(g), "geom") for g in geoms)
    return BodySegments(ends, radius, names)


def body_masks(
    env, physics_states: np.ndarray, scenes: np.ndarray, progress: bool = False
) -> np.ndarray:
    """``(F, S, S)`` bool: the pixels of ``env``'s frames (its image size and camera) that
    MuJoCo's segmentation rendering gives to the moving geoms."""
    geoms = moving_geoms(env)
    size = env.image_size
    masks = np.empty((len(physics_states), size, size), bool)
    camera = Camera(env.physics, height=size, width=size, camera_id=env.camera_id)
    for index in tqdm(range(len(masks)), desc="body masks", unit="frame", disable=not progress):
        with env.at_physics_state(physics_states[index], scenes[index]):
            segmentation = camera.render(segmentation=True)
        is_geom = segmentation[..., 1] == _GEOM_OBJECT
        masks[index] = is_geom & np.isin(segmentation[..., 0], geoms)
    return masks
