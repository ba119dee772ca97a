import numpy as np
import pytest
import torch

from s2p_gym.envs.body_geometry import body_masks, body_segments, env_for_dataset, moving_geoms
from s2p_gym.envs.pixel_env import S2PPixelEnv
from s2p_gym.models.pose import capsule_maps


def rollout(env: S2PPixelEnv, steps: int, seed: int = 0):
    """Physics states and scenes of a short random episode, and its frames."""
    env.action_space.seed(seed)
    observation, info = env.reset(seed=seed)
    physics, scenes, frames = [info["physics"]], [info["scene"]], [observation["pixels"]]
    for _ in range(steps):
        observation, _, _, _, info = env.step(env.action_space.sample())
        physics.append(info["physics"])
        scenes.append(info["scene"])
        frames.append(observation["pixels"])
    return np.array(physics), np.array(scenes), np.array(frames)


def test_moving_geoms_leave_out_the_arena_but_keep_what_the_task_moves():
    env = S2PPixelEnv("reacher-easy", image_size=32)
    names = [env.physics.model.id2name(int(g), "geom") for g in moving_geoms(env)]
    # The floor, the walls and the arm's fixed root stay out; the target the task places is in.
    assert names == ["target", "arm", "hand", "finger"]
    env.close()


@pytest.mark.parametrize("task", ["reacher-easy", "cheetah-run"])
def test_projected_capsules_cover_the_segmented_bodies(task):
    env = S2PPixelEnv(task, image_size=32)
    physics, scenes, frames = rollout(env, 12)
    segments = body_segments(env, physics, scenes)
    masks = body_masks(env, physics, scenes)
    assert segments.ends.shape == (13, len(moving_geoms(env)), 2, 2)
    assert segments.keypoints.shape == (13, 4 * len(moving_geoms(env)))
    assert masks.shape == (13, 32, 32) and masks.any(axis=(1, 2)).all()
    radius = torch.from_numpy(np.median(segments.radius, axis=0))
    drawn = capsule_maps(torch.from_numpy(segments.ends), radius, 32).amax(dim=1).numpy() > 0.5
    iou = (drawn & masks).sum() / (drawn | masks).sum()
    assert iou > 0.85
    # Reading the geometry leaves the episode where it was: the next frame is unchanged.
    expected = env.render_physics_state(physics[-1], scenes[-1])
    np.testing.assert_array_equal(expected, frames[-1])
    env.close()


def test_env_for_dataset_needs_an_s2p_dataset_id():
    env = env_for_dataset("s2p/walker-walk-random-v0", image_size=24)
    assert env.spec_row.name == "walker-walk" and env.image_size == 24
    env.close()
    with pytest.raises(ValueError, match="s2p dataset id"):
        env_for_dataset("D4RL/door/human-v2")
