"""The tracking camera and the floor, from a task's MuJoCo model and stored physics states.

:func:`fit_floor_camera` reads what :func:`s2p_gym.models.floor.floor_maps` needs (the
camera's fixed orientation and field of view, the floor plane's height, extent and checker
period) and fits the camera's tracking from training states (:class:`FloorCamera`);
:func:`camera_positions` gives the exact camera of every stored physics state, what the
generator trains and is scored on.

The checker period: MuJoCo's builtin ``checker`` texture is two tiles by two, and a
``texuniform`` material repeats it ``texrepeat`` times per two world units on a plane
(rendering the floor shifted by the period reproduces the frame; ``tests/test_floor.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from s2p_gym.models.floor import FloorCamera

__all__ = ["CameraTrack", "camera_positions", "fit_floor_camera", "floor_geom", "root_x_joint"]

_PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
_TRACKING_MODES = (
    int(mujoco.mjtCamLight.mjCAMLIGHT_TRACK),
    int(mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM),
)
CHECKER_SPAN = 2.0
"""World units one repeat of a ``texuniform`` checker spans on a plane at ``texrepeat`` 1."""


class CameraTrack(NamedTuple):
    """Per stored frame: the root's world x ``(F,)`` and the camera's world ``(x, z)``
    ``(F, 2)``."""

    root_x: np.ndarray
    camera: np.ndarray


def _check_tracking(env) -> None:
    model, camera = env.physics.model, env.camera_id
    if int(model.cam_mode[camera]) not in _TRACKING_MODES:
        raise ValueError(
            f"{env.spec_row.name}'s camera {model.id2name(camera, 'camera')!r} is fixed: the "
            "floor never moves in its frames, so floor maps would tell the generator nothing. "
            "Train without --floor-maps."
        )


def floor_geom(env) -> int:
    """The id of the task's floor: its one plane geom."""
    model = env.physics.model
    planes = [g for g in range(model.ngeom) if int(model.geom_type[g]) == _PLANE]
    if len(planes) != 1:
        raise ValueError(
            f"{env.spec_row.name} has {len(planes)} plane geoms; floor maps need exactly one floor."
        )
    return planes[0]


def root_x_joint(env) -> int:
    """The id of the slide joint that moves the tracked body along the world x."""
    model = env.physics.model
    for joint in range(model.njnt):
        axis = model.jnt_axis[joint]
        if int(model.jnt_type[joint]) == _SLIDE and np.allclose(axis, (1.0, 0.0, 0.0)):
            return joint
    raise ValueError(f"{env.spec_row.name} has no slide joint along x to track the camera by.")


def _velocity_offset(env) -> int:
    """Where the state's ``velocity`` block (the physics' qvel) starts."""
    offset = 0
    for name, size in env.spec_row.state_layout:
        if name == "velocity":
            return offset
        offset += size
    raise ValueError(f"{env.spec_row.name}'s state has no velocity block to integrate.")


def camera_positions(env, physics_states: np.ndarray, scenes: np.ndarray) -> CameraTrack:
    """The root x and the camera of ``env`` at each stored ``physics_states (F, P)``
    (``physics.get_state()``: qpos first, so the root x is at its qpos address)."""
    _check_tracking(env)
    physics, camera = env.physics, env.camera_id
    qpos_index = int(physics.model.jnt_qposadr[root_x_joint(env)])
    positions = np.empty((len(physics_states), 2))
    for index in range(len(physics_states)):
        with env.at_physics_state(physics_states[index], scenes[index]):
            positions[index] = physics.data.cam_xpos[camera][[0, 2]]
    root_x = np.asarray(physics_states, np.float64)[:, qpos_index].copy()
    return CameraTrack(root_x, positions)


def _least_squares(states: np.ndarray, targets: np.ndarray) -> np.ndarray:
    features = np.concatenate([states, np.ones((len(states), 1))], axis=1)
    weights, *_ = np.linalg.lstsq(features, targets, rcond=None)
    return weights


def fit_floor_camera(
    env, states: np.ndarray, physics_states: np.ndarray, scenes: np.ndarray
) -> tuple[FloorCamera, dict]:
    """The :class:`FloorCamera` of ``env``'s camera and floor, its tracking fitted on the
    frames ``states (F, ns)`` with their stored physics, and the fit's figures (residuals in
    world units and in pixels of a 64 px frame at the body's depth)."""
    _check_tracking(env)
    model, data, camera = env.physics.model, env.physics.data, env.camera_id
    floor = floor_geom(env)
    material = int(model.geom_matid[floor])
    if material < 0 or not model.mat_texuniform[material]:
        raise ValueError(
            f"{env.spec_row.name}'s floor has no uniform texture; floor maps model a checker."
        )
    track = camera_positions(env, physics_states, scenes)
    cameras_y = []
    with env.at_physics_state(physics_states[0], scenes[0]):
        rotation = data.cam_xmat[camera].copy()
        cameras_y.append(float(data.cam_xpos[camera][1]))
    floor_frame = model.geom_quat[floor]
    if not np.allclose(np.abs(floor_frame), (1.0, 0.0, 0.0, 0.0)):
        raise ValueError(f"{env.spec_row.name}'s floor is not horizontal.")
    states = np.asarray(states, np.float64)
    offset = _least_squares(states, track.camera[:, 0] - track.root_x)
    height = _least_squares(states, track.camera[:, 1])
    floor_camera = FloorCamera(
        rotation=rotation.tolist(),
        fovy=float(model.cam_fovy[camera]),
        camera_y=cameras_y[0],
        floor_z=float(model.geom_pos[floor][2]),
        floor_center=model.geom_pos[floor][:2].tolist(),
        floor_half_size=model.geom_size[floor][:2].tolist(),
        period=CHECKER_SPAN / float(model.mat_texrepeat[material][0]),
        root_position_index=int(model.jnt_qposadr[root_x_joint(env)]),
        root_velocity_index=_velocity_offset(env) + int(model.jnt_dofadr[root_x_joint(env)]),
        agent_dt=env.agent_dt,
        offset_weights=offset.tolist(),
        height_weights=height.tolist(),
    )
    fitted = floor_camera.camera(states, track.root_x)
    residual = np.abs(fitted - track.camera)
    depth = abs(floor_camera.camera_y) or 1.0  # the bodies move in the plane y = 0
    pixels_per_unit = 32.0 / (depth * np.tan(np.deg2rad(floor_camera.fovy) / 2.0))
    report = {
        "frames": len(states),
        "offset_residual_mean": float(residual[:, 0].mean()),
        "height_residual_mean": float(residual[:, 1].mean()),
        "offset_residual_px64_p95": float(np.percentile(residual[:, 0], 95) * pixels_per_unit),
        "height_residual_px64_p95": float(np.percentile(residual[:, 1], 95) * pixels_per_unit),
    }
    return floor_camera, report
