"""Floor maps: the geometry, the camera's tracking, and a generator that draws the floor."""

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from tiny_models import tiny_dynamics, tiny_generator, tiny_offline_data

from s2p_gym.augment import AugmentConfig, augment
from s2p_gym.data.build import BuildConfig, build_dataset
from s2p_gym.envs.camera_geometry import camera_positions, fit_floor_camera
from s2p_gym.envs.pixel_env import S2PPixelEnv
from s2p_gym.envs.synthetic_env import Imagination, SyntheticEnv, SyntheticVectorEnv
from s2p_gym.evaluation.generator_quality import EvaluateGeneratorConfig, evaluate_generator
from s2p_gym.models.floor import FLOOR_CHANNELS, FloorCamera, floor_maps
from s2p_gym.models.generator import (
    FLOOR_FIELDS,
    GeneratorArchitecture,
    GeneratorConfig,
    S2PGenerator,
    saved_config,
)
from s2p_gym.training.generator import GeneratorTrainConfig, check_compatible, train
from s2p_gym.training.run import RunConfig

DATASET = "s2p/cheetah-run-random"
SIZE = 32


def side_camera(**overrides) -> FloorCamera:
    """A camera 3 m to the side of the plane y = 0, 0.6 m above the floor, looking along +y
    (cheetah's), over an unbounded floor."""
    values = dict(
        rotation=[1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0],
        fovy=45.0,
        camera_y=-3.0,
        floor_z=0.0,
        floor_center=[0.0, 0.0],
        floor_half_size=[0.0, 0.0],
        period=2.0,
        root_position_index=0,
        root_velocity_index=1,
        agent_dt=0.04,
        offset_weights=[0.0, 0.0, 0.1],
        height_weights=[0.0, 0.0, 0.6],
    )
    return FloorCamera(**(values | overrides))


def maps_at(floor: FloorCamera, x: float, z: float = 0.6) -> torch.Tensor:
    return floor_maps(floor, torch.tensor([[x, z]], dtype=torch.float64), SIZE)[0]


def test_floor_maps_move_by_the_pixels_the_camera_moves():
    floor = side_camera()
    maps = maps_at(floor, 0.3)
    assert maps.shape == (FLOOR_CHANNELS, SIZE, SIZE)
    # The camera looks level: the upper half of its rays never meet the floor.
    assert maps[:, : SIZE // 2].abs().max() == 0 and maps[0, -1].min() == 1
    # One period on, the same tiles; a quarter period on, the fundamental's phase turns by
    # pi / 2 (sin becomes cos) while the y phase, set by the height alone, stays.
    torch.testing.assert_close(maps_at(floor, 0.3 + floor.period), maps, atol=1e-5, rtol=0)
    quarter = maps_at(floor, 0.3 + floor.period / 4)
    torch.testing.assert_close(quarter[1], maps[2], atol=1e-5, rtol=0)
    torch.testing.assert_close(quarter[3:5], maps[3:5], atol=1e-6, rtol=0)
    # On the bottom row the floor is (z / (-d_z)) world units per unit of u away: a camera
    # moved by three of that row's pixels shows the row three columns on.
    row, shift = SIZE - 1, 3
    focal = 1.0 / math.tan(math.radians(floor.fovy) / 2)
    v = (row + 0.5) * 2 / SIZE - 1
    pixel_width = 0.6 / (v / focal) / focal * 2 / SIZE
    moved = maps_at(floor, 0.3 + shift * pixel_width)
    torch.testing.assert_close(moved[:, row, :-shift], maps[:, row, shift:], atol=1e-5, rtol=0)
    # A floor 1.6 m deep seen from 3 m away: the rays of rows 23-25 meet it (y = -0.6 .. 0.5),
    # those further up pass its far edge and those of the bottom row fall short of it.
    bounded = maps_at(side_camera(floor_half_size=[0.0, 0.8]), 0.3)
    assert bounded[0, 23:26].min() == 1
    assert bounded[0, 17].max() == 0 and bounded[0, -1].max() == 0


def test_floor_camera_round_trips_and_checks_its_values():
    floor = side_camera()
    assert FloorCamera.from_dict(floor.to_dict()) == floor
    with pytest.raises(ValueError, match="unknown keys"):
        FloorCamera.from_dict(floor.to_dict() | {"extra": 1})
    with pytest.raises(ValueError, match="state_dim"):
        side_camera(height_weights=[0.6])
    with pytest.raises(ValueError, match="NaN"):
        side_camera(period=float("nan"))


def random_episode(task: str, steps: int, seed: int = 0):
    env = S2PPixelEnv(task, image_size=SIZE, obs_type="state")
    rng = np.random.default_rng(seed)
    state, info = env.reset(seed=seed)
    states, physics, scenes = [state], [info["physics"]], [info["scene"]]
    for _ in range(steps):
        state, _, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        states.append(state), physics.append(info["physics"]), scenes.append(info["scene"])
    return env, np.stack(states), np.stack(physics), np.stack(scenes)


def test_the_fitted_camera_matches_the_simulator_and_the_rendered_tiles():
    env, states, physics, scenes = random_episode("cheetah-run", 30)
    try:
        floor, report = fit_floor_camera(env, states, physics, scenes)
        exact = camera_positions(env, physics, scenes)
        np.testing.assert_allclose(floor.root_x(physics), exact.root_x)
        # The state predicts the camera to a fraction of a pixel, and integrating the root's
        # velocity keeps it within a few centimetres over 30 steps.
        assert report["offset_residual_px64_p95"] < 1 and report["height_residual_px64_p95"] < 1
        tracked = floor.track(states, exact.root_x[0])
        assert np.abs(tracked - exact.camera).max() < 0.05

        # Rendered with the body one period further along, the frame repeats; half a period
        # on, the tiles swap colours.
        def render(dx):
            moved = physics[5].copy()
            moved[floor.root_position_index] += dx
            return env.render_physics_state(moved, scenes[5]).astype(np.float64)

        same = np.abs(render(floor.period) - render(0.0)).mean()
        half = np.abs(render(floor.period / 2) - render(0.0)).mean()
        assert same < 0.1 * half
    finally:
        env.close()
    fixed, states, physics, scenes = random_episode("cartpole-swingup", 2)
    try:
        with pytest.raises(ValueError, match="fixed"):
            fit_floor_camera(fixed, states, physics, scenes)
    finally:
        fixed.close()


@pytest.fixture(scope="module")
def cheetah(tmp_path_factory):
    """A 2-episode cheetah-run dataset at 32 px (its camera tracks the body)."""
    root = tmp_path_factory.mktemp("minari")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(root))
        build_dataset(BuildConfig(name="cheetah-run-random", steps=500, image_size=SIZE))
        yield root


def floor_config(out, **overrides) -> GeneratorTrainConfig:
    model = GeneratorArchitecture(
        w_dim=16,
        base_channels=8,
        max_channels=16,
        mat_hidden=8,
        pe_frequencies=2,
        image_encoder=True,
        image_skips=True,
        floor_maps=True,
    )
    values = dict(
        dataset=DATASET,
        steps=2,
        batch_size=2,
        unroll=2,
        checkpoint_every=2,
        sample_every=2,
        holdout_fraction=0.5,
        holdout_eval_episodes=1,
        model=model,
        run=RunConfig(out=str(out), threads=1),
    )
    return GeneratorTrainConfig(**(values | overrides))


def test_a_floor_generator_trains_resumes_evaluates_and_drives_the_synthetic_env(
    cheetah, tmp_path, monkeypatch
):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(cheetah))
    out = tmp_path / "floor"
    train(floor_config(out))
    assert (out / "floor.json").is_file()
    generator = S2PGenerator.load(out)
    assert generator.config.floor_maps and generator.floor is not None
    assert generator.config.conditioning_channels == 3 + FLOOR_CHANNELS
    with pytest.raises(ValueError, match="camera"):
        generator(torch.zeros(1, 17), torch.zeros(1, 3, SIZE, SIZE))
    # The same fit on resuming: its config matches the checkpoint's.
    resumed = floor_config(out, steps=3, run=RunConfig(out=str(out), threads=1, resume=True))
    summary = train(resumed)
    assert summary["steps"] == 3

    report = evaluate_generator(
        EvaluateGeneratorConfig(
            checkpoint=str(out),
            dataset=DATASET,
            horizons=(1,),
            stride=50,
            body_region=False,
            lpips_net="none",
            json=str(tmp_path / "evaluation.json"),
        )
    )
    episode = report["episode"]
    assert np.isfinite(episode["psnr"]) and np.isfinite(episode["tracked_psnr"])
    assert len(report["episode_by_step"]["tracked_ssim"]) == 250
    assert (tmp_path / "evaluation_ssim_by_step.png").is_file()

    real = S2PPixelEnv("cheetah-run", image_size=SIZE)
    env = SyntheticEnv(dynamics=tiny_dynamics(17, 6), generator=str(out), dataset=DATASET)
    assert env.observation_space == real.observation_space
    assert env.action_space == real.action_space
    real.close()
    observation, _ = env.reset(seed=0)
    start_x = env._root_x.copy()
    for _ in range(3):
        observation, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(observation)
    assert env._root_x.shape == (1,) and not np.array_equal(env._root_x, start_x)
    vector = SyntheticVectorEnv(2, imagination=env.imagination, horizon=2)
    vector.reset(seed=0)
    for _ in range(4):  # through an autoreset
        observations, *_ = vector.step(vector.action_space.sample())
    assert vector.observation_space.contains(observations)


def tiny_floor_generator(state_dim: int = 17, size: int = 16) -> S2PGenerator:
    """An untrained generator with floor maps, its camera tracking state entry 3's velocity."""
    floor = side_camera(
        root_velocity_index=3,
        offset_weights=[0.0] * state_dim + [0.1],
        height_weights=[0.0] * state_dim + [0.6],
    )
    return tiny_generator(state_dim, size, floor_maps=True, floor_camera=floor.to_dict())


def start_data(with_physics: bool = True):
    """Cheetah-sized random episodes; with physics states whose root x (entry 0) is 10 + the
    frame index, so that every start frame's root x is known."""
    data = tiny_offline_data(17, 6)
    if with_physics:
        data.physics = np.zeros((len(data.states), 18))
        data.physics[:, 0] = 10.0 + np.arange(len(data.states))
    return data


def test_the_imagination_tracks_the_root_x_outside_the_observation():
    generator, dynamics = tiny_floor_generator(), tiny_dynamics(17, 6)
    floor = generator.floor
    with pytest.raises(ValueError, match="with_physics"):
        Imagination(dynamics, generator, start_data(with_physics=False), task="cheetah-run")
    imagination = Imagination(dynamics, generator, start_data(), task="cheetah-run")
    rng = np.random.default_rng(0)
    frames, states, initial, previous, _ = imagination.start(rng, 3)
    root_x = imagination.start_root_x(frames)
    np.testing.assert_array_equal(root_x, 10.0 + frames)
    actions = np.zeros((3, 6), np.float32)
    with pytest.raises(ValueError, match="root_x"):
        imagination.step(states, initial, previous, actions, rng)
    result = imagination.step(states, initial, previous, actions, np.random.default_rng(1), root_x)
    # The trapezoid rule on the imagined root velocity, over one agent step.
    velocity = (states[:, 3].astype(np.float64) + result["state"][:, 3]) / 2
    np.testing.assert_allclose(result["root_x"], root_x + floor.agent_dt * velocity)
    # The camera moves the floor in the frame: the same step from another root x draws
    # another frame.
    moved = imagination.step(
        states, initial, previous, actions, np.random.default_rng(1), root_x + 0.5
    )
    np.testing.assert_array_equal(moved["state"], result["state"])
    assert not np.array_equal(moved["pixels"], result["pixels"])

    # The env's spaces are those of a generator without floor maps (the real env's): the
    # root x is the env's own, never in the observation.
    plain = SyntheticEnv(
        dynamics=dynamics, generator=tiny_generator(17), dataset=start_data(), task="cheetah-run"
    )
    env = SyntheticEnv(imagination=imagination, horizon=3)
    assert env.observation_space == plain.observation_space
    assert env.action_space == plain.action_space
    observation, info = env.reset(seed=0)
    assert set(observation) == {"pixels", "state"} and set(info) == {"start_frame"}
    np.testing.assert_array_equal(env._root_x, [10.0 + info["start_frame"]])
    for _ in range(3):
        start_x, state = env._root_x.copy(), env._state.copy()
        observation, _, _, _, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(observation)
        assert set(info) == {"raw_reward", "uncertainty", "member"}
        expected = start_x + floor.agent_dt * (state[:, 3] + observation["state"][3]) / 2
        np.testing.assert_allclose(env._root_x, expected, rtol=1e-6)
    vector = SyntheticVectorEnv(2, imagination=imagination, horizon=2)
    _, infos = vector.reset(seed=0)
    np.testing.assert_array_equal(vector._root_x, 10.0 + infos["start_frame"])
    for _ in range(3):  # the third step resets both envs (next-step autoreset)
        observations, _, _, _, infos = vector.step(vector.action_space.sample())
    assert vector.observation_space.contains(observations)
    np.testing.assert_array_equal(vector._root_x, 10.0 + infos["start_frame"])


def test_a_states_only_imagination_needs_no_floor():
    """No generator, no frames drawn: nothing to track, and the start data needs no physics."""
    data = start_data(with_physics=False)
    data.frames_chw = None
    imagination = Imagination(
        tiny_dynamics(17, 6), None, data, task="cheetah-run", states_only=True
    )
    rng = np.random.default_rng(0)
    frames, states, initial, previous, _ = imagination.start(rng, 2)
    assert imagination.start_root_x(frames) is None
    result = imagination.step(states, initial, previous, np.zeros((2, 6), np.float32), rng)
    assert result["root_x"] is None and result["frame"] is None
    env = SyntheticEnv(imagination=imagination, obs_type="state", horizon=2)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    assert env._root_x is None


def test_augmentation_with_a_floor_generator_starts_from_the_physics(
    cheetah, tmp_path, monkeypatch
):
    """augment reads the source's physics states when, and only when, its generator has floor
    maps (it loads the data before the models)."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(cheetah))
    tiny_floor_generator(size=SIZE).save(tmp_path / "generator")
    tiny_dynamics(17, 6).save(tmp_path / "dynamics")
    assert saved_config(tmp_path / "generator").floor_maps
    config = AugmentConfig(
        dataset=DATASET,
        generator=str(tmp_path / "generator"),
        dynamics=str(tmp_path / "dynamics"),
        horizon=2,
        transitions=4,
        batch_size=2,
        name="s2p/cheetah-run-floor-s2p",
    )
    card = augment(config)
    assert card["synthetic_transitions"] == 4 and card["image_size"] == SIZE


def test_the_floor_fields_are_written_only_with_floor_maps(tmp_path):
    plain = tiny_generator(17).config
    assert not set(FLOOR_FIELDS) & set(plain.to_dict())
    assert GeneratorConfig.from_dict(plain.to_dict()) == plain
    floor = tiny_floor_generator().config
    assert GeneratorConfig.from_dict(floor.to_dict()) == floor
    with pytest.raises(ValueError, match="missing keys"):  # one without the other
        GeneratorConfig.from_dict(plain.to_dict() | {"floor_maps": False})
    # Resuming a run without floor maps with them (or the reverse) is refused, although the
    # saved config leaves the floor fields out.
    checkpoint = tmp_path / "checkpoint"
    checkpoint.mkdir()
    trainer = {"generator": plain.to_dict(), "config": {"discriminator_norm": "instance"}}
    (checkpoint / "trainer.json").write_text(json.dumps(trainer))
    asked = dataclasses.replace(plain, floor_maps=True, floor_camera=floor.floor_camera)
    with pytest.raises(ValueError, match="floor_maps"):
        check_compatible(tmp_path, checkpoint, asked, None, {}, "resume")
    check_compatible(tmp_path, checkpoint, plain, None, {}, "resume")
