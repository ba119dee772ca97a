import multiprocessing
import pickle
import subprocess
import sys
import threading

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import s2p_gym
from s2p_gym.envs import pixel_env, render_contexts
from s2p_gym.envs.cheetah_jump import JUMP_HEIGHT
from s2p_gym.tasks import TASKS, get_task


def make(task_name: str, **kwargs) -> gym.Env:
    return gym.make(get_task(task_name).env_id, **kwargs)


def rollout(env: gym.Env, seed: int, steps: int):
    """Observations, rewards and infos of ``steps`` seeded random steps."""
    env.action_space.seed(seed)
    observation, info = env.reset(seed=seed)
    observations, rewards, infos = [observation], [], [info]
    for _ in range(steps):
        observation, reward, _, _, info = env.step(env.action_space.sample())
        observations.append(observation)
        rewards.append(reward)
        infos.append(info)
    return observations, rewards, infos


@pytest.fixture(scope="module")
def shared_env():
    """``shared_env(task_name)``: one env per task for the tests that reset it with a seed of
    their own (a reset makes the episode a function of its seed alone), closed at the end."""
    made: dict[str, gym.Env] = {}

    def get(task_name: str) -> gym.Env:
        if task_name not in made:
            made[task_name] = make(task_name)
        return made[task_name]

    yield get
    for env in made.values():
        env.close()


def test_check_env_passes_on_every_id(task_name):
    env = make(task_name, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_spaces_and_shapes(task_name, shared_env):
    spec = get_task(task_name)
    env = shared_env(task_name)
    observation, info = env.reset(seed=0)
    assert env.observation_space["pixels"].shape == (64, 64, 3)
    assert observation["pixels"].dtype == np.uint8 and observation["pixels"].shape == (64, 64, 3)
    assert observation["state"].dtype == np.float32 and observation["state"].shape == (
        spec.state_dim,
    )
    assert env.action_space.low.min() == -1 and env.action_space.high.max() == 1
    assert info["physics"].dtype == np.float64
    assert info["scene"].shape == (len(spec.scene_fields),)


@pytest.mark.parametrize("image_size", [84, 128])
def test_other_image_sizes(image_size):
    env = make("walker-walk", image_size=image_size, render_mode="rgb_array")
    observation, _ = env.reset(seed=1)
    assert observation["pixels"].shape == (image_size, image_size, 3)
    assert env.render().shape == (image_size, image_size, 3)
    env.close()


def test_obs_types():
    pixels_env = make("cartpole-swingup", obs_type="pixels")
    pixels, _ = pixels_env.reset(seed=0)
    assert pixels.shape == (64, 64, 3) and pixels_env.observation_space.contains(pixels)
    state_env = make("cartpole-swingup", obs_type="state")
    state, _ = state_env.reset(seed=0)
    assert state.shape == (5,) and state_env.observation_space.contains(state)
    with pytest.raises(ValueError, match="obs_type"):
        make("cartpole-swingup", obs_type="rgb")


def test_episode_length_is_the_table(task_name):
    """Truncation exactly at the table's policy steps; no task terminates on its own."""
    spec = get_task(task_name)
    env = make(task_name, obs_type="state")
    env.reset(seed=0)
    for step in range(1, spec.episode_steps + 1):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (step == spec.episode_steps)
    env.close()


def test_same_seed_same_bytes(task_name, shared_env):
    env = shared_env(task_name)
    first, first_rewards, first_infos = rollout(env, seed=7, steps=12)
    second, second_rewards, second_infos = rollout(make(task_name), seed=7, steps=12)
    for a, b in zip(first, second, strict=True):
        assert a["pixels"].tobytes() == b["pixels"].tobytes()
        assert a["state"].tobytes() == b["state"].tobytes()
    assert first_rewards == second_rewards
    assert all(
        np.array_equal(a["physics"], b["physics"])
        for a, b in zip(first_infos, second_infos, strict=True)
    )
    other, _, _ = rollout(env, seed=8, steps=0)  # another seed, and a reset mid-episode
    assert not np.array_equal(other[0]["state"], first[0]["state"])


def test_rerender_from_info_is_exact(task_name, shared_env):
    """A frame renders again from info['physics'] and info['scene'], byte for byte, and doing
    so mid-episode leaves the episode as it would have been."""
    env = shared_env(task_name)
    observations, _, infos = rollout(env, seed=3, steps=6)
    unwrapped = env.unwrapped
    for observation, info in zip(observations, infos, strict=True):
        frame = unwrapped.render_physics_state(info["physics"], info["scene"])
        assert frame.tobytes() == observation["pixels"].tobytes()
        state = unwrapped.state_from_physics(info["physics"], info["scene"])
        np.testing.assert_array_equal(state, observation["state"])
    # A never-reset env (what a dataset's recover_environment() gives) draws them alike.
    reference = make(task_name)
    for observation, info in zip(observations, infos, strict=True):
        frame = reference.unwrapped.render_physics_state(info["physics"], info["scene"])
        assert frame.tobytes() == observation["pixels"].tobytes()
    # Continue after the re-renders; compare with an env that never re-rendered.
    reference_observations, _, _ = rollout(reference, seed=3, steps=6)
    action = np.full(env.action_space.shape, 0.3, dtype=np.float32)
    continued = env.step(action)[0]
    uninterrupted = reference.step(action)[0]
    assert continued["pixels"].tobytes() == uninterrupted["pixels"].tobytes()
    assert continued["state"].tobytes() == uninterrupted["state"].tobytes()
    np.testing.assert_array_equal(observations[-1]["state"], reference_observations[-1]["state"])


def test_rerender_checks_inputs_and_leaves_the_episode_alone():
    env = make("reacher-easy")
    _, info = env.reset(seed=0)
    with pytest.raises(ValueError, match="scene"):
        env.unwrapped.render_physics_state(info["physics"])
    with pytest.raises(ValueError, match="physics state of shape"):
        env.unwrapped.render_physics_state(np.stack([info["physics"]] * 2), [0.1, 0.1])
    with pytest.raises(ValueError, match="NaN"):
        env.unwrapped.render_physics_state(info["physics"] * np.nan, info["scene"])
    np.testing.assert_array_equal(env.unwrapped.scene_state(), info["scene"])


def test_reacher_scene_is_the_target():
    env = make("reacher-easy")
    targets = {tuple(env.reset(seed=seed)[1]["scene"]) for seed in range(4)}
    assert len(targets) == 4  # the target moves from episode to episode


def test_cheetah_jump_reward_is_its_definition():
    env = make("cheetah-jump", action_repeat=1).unwrapped
    env.reset(seed=0)
    action = np.zeros(6, dtype=np.float32)
    _, reward, _, _, info = env.step(action)
    assert info["reward_terms"]["jump_height"] < JUMP_HEIGHT and reward == 0.0
    # Lift the torso 0.5 m above its reset height; one 10 ms step later it is still >= 0.3.
    env.physics.named.data.qpos["rootz"] += 0.5
    _, reward, _, _, info = env.step(action)
    assert info["reward_terms"]["jump_height"] >= JUMP_HEIGHT and reward == 1.0
    # With the table's repeat, the reward counts the physics steps spent in the air.
    repeated = make("cheetah-jump").unwrapped
    repeated.reset(seed=0)
    repeated.physics.named.data.qpos["rootz"] += 0.5
    _, reward, _, _, _ = repeated.step(action)
    assert reward == float(repeated.action_repeat)


def test_walker_reward_terms_recombine():
    env = make("walker-walk", action_repeat=1)
    env.reset(seed=0)
    for _ in range(10):
        _, reward, _, _, info = env.step(env.action_space.sample())
        terms = info["reward_terms"]
        assert reward == pytest.approx(terms["stand_reward"] * (5 * terms["move_reward"] + 1) / 6)


def test_cartpole_reward_terms_recombine():
    env = make("cartpole-swingup", action_repeat=1)
    env.reset(seed=0)
    for _ in range(10):
        _, reward, _, _, info = env.step(env.action_space.sample())
        assert reward == pytest.approx(np.prod(list(info["reward_terms"].values())))


def test_rewards_are_summed_over_the_repeat():
    """One policy step of repeat 4 pays what four repeat-1 steps pay."""
    repeat_env = make("cheetah-run", obs_type="state")
    single_env = make("cheetah-run", obs_type="state", action_repeat=1)
    repeat_env.reset(seed=5)
    single_env.reset(seed=5)
    action = np.linspace(-1, 1, 6).astype(np.float32)
    _, repeat_reward, _, _, _ = repeat_env.step(action)
    single_rewards = [single_env.step(action)[1] for _ in range(4)]
    assert repeat_reward == pytest.approx(sum(single_rewards))


def test_bad_actions_raise_and_large_ones_clip():
    env = make("reacher-easy", obs_type="state")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0.0]))
    clipped_env = make("reacher-easy", obs_type="state")
    clipped_env.reset(seed=0)
    large, _, _, _, _ = env.step(np.array([5.0, -7.0]))
    unit, _, _, _, _ = clipped_env.step(np.array([1.0, -1.0]))
    np.testing.assert_array_equal(large, unit)


def test_step_before_reset_is_an_error():
    env = make("reacher-easy").unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))


def test_render_quality_changes_pixels_not_state():
    fast, _, _ = rollout(make("walker-walk"), seed=2, steps=3)
    suite, _, _ = rollout(make("walker-walk", render_quality="suite"), seed=2, steps=3)
    assert not np.array_equal(fast[-1]["pixels"], suite[-1]["pixels"])
    np.testing.assert_array_equal(fast[-1]["state"], suite[-1]["state"])


def test_envs_of_one_task_share_a_rendering_context_and_draw_the_same_bytes(monkeypatch):
    """Reacher moves its target at every reset, so the lent context meets a model that
    changed after it was made; a second env keeps drawing after the first one closed."""
    first, second = make("reacher-easy"), make("reacher-easy", image_size=32)
    first.reset(seed=1)
    second.reset(seed=2)
    assert first.unwrapped.physics.contexts is second.unwrapped.physics.contexts
    first.close()
    _, info = second.reset(seed=3)
    frames = [second.unwrapped.render_physics_state(info["physics"], info["scene"])]
    frames.append(second.step(second.action_space.sample())[0]["pixels"])
    physics, scene = second.unwrapped.physics.get_state(), second.unwrapped.scene_state()
    shared = second.unwrapped.physics.contexts
    second.close()

    monkeypatch.setattr(pixel_env, "model_key", lambda physics: None)  # contexts of its own
    alone = make("reacher-easy", image_size=32)
    alone.reset(seed=0)
    assert alone.unwrapped.physics.contexts is not shared
    again = alone.unwrapped.render_physics_state(info["physics"], info["scene"])
    np.testing.assert_array_equal(again, frames[0])
    np.testing.assert_array_equal(alone.unwrapped.render_physics_state(physics, scene), frames[1])
    alone.close()


def test_idle_rendering_contexts_beyond_the_limit_are_freed(monkeypatch):
    monkeypatch.setattr(render_contexts, "IDLE_CONTEXTS", 0)
    monkeypatch.setattr(pixel_env, "model_key", lambda physics: "a model no other env has")
    env = make("cartpole-swingup")
    env.reset(seed=0)
    contexts = env.unwrapped.physics.contexts
    pickle.loads(pickle.dumps(env.unwrapped._context_lease)).release()  # a copy holds no lease
    env.close()
    assert contexts.mujoco.ptr is None  # freed when its last env closed, and only then


def test_a_state_env_that_draws_borrows_the_context_of_its_task():
    drawing = make("cartpole-swingup")
    _, info = drawing.reset(seed=0)
    state_env = make("cartpole-swingup", obs_type="state")
    assert state_env.unwrapped._model_key is None  # one that never draws takes no key
    frame = state_env.unwrapped.render_physics_state(info["physics"], info["scene"])
    assert state_env.unwrapped.physics.contexts is drawing.unwrapped.physics.contexts
    here = drawing.unwrapped.render_physics_state(info["physics"], info["scene"])
    np.testing.assert_array_equal(frame, here)
    state_env.close()
    drawing.close()


def test_another_thread_draws_with_a_context_of_its_own():
    env = make("cartpole-swingup")
    _, info = env.reset(seed=0)
    drawn = {}

    def draw_elsewhere():
        other = make("cartpole-swingup")
        other.reset(seed=0)
        drawn["contexts"] = other.unwrapped.physics.contexts
        drawn["frame"] = other.unwrapped.render_physics_state(info["physics"], info["scene"])
        other.close()

    thread = threading.Thread(target=draw_elsewhere)
    thread.start()
    thread.join()
    assert drawn["contexts"] is not env.unwrapped.physics.contexts
    here = env.unwrapped.render_physics_state(info["physics"], info["scene"])
    np.testing.assert_array_equal(drawn["frame"], here)
    env.close()


def _draw_in_a_forked_child() -> None:
    """Exits 1 where the child sees its parent's contexts (it cannot use them on a GPU)."""
    if render_contexts._contexts:
        sys.exit(1)
    for task_name in ("reacher-easy", "finger-spin"):  # with the limit of 1, one is freed
        child_env = make(task_name)
        child_env.reset(seed=0)
        child_env.close()
    sys.exit(0 if len(render_contexts._contexts) == 1 else 2)


def test_a_forked_child_makes_its_own_contexts_and_never_frees_its_parents(monkeypatch):
    monkeypatch.setattr(render_contexts, "IDLE_CONTEXTS", 1)
    for task_name in ("cartpole-swingup", "ball-in-cup-catch"):
        env = make(task_name)
        env.reset(seed=0)
        env.close()
    child = multiprocessing.get_context("fork").Process(target=_draw_in_a_forked_child)
    child.start()
    child.join(timeout=120)
    assert child.exitcode == 0
    again = make("ball-in-cup-catch")  # the parent's context is still there, and draws
    assert again.reset(seed=0)[0]["pixels"].std() > 0
    assert again.unwrapped.physics.contexts in render_contexts._contexts.values()
    again.close()


def test_async_vector_env_after_rendering_in_the_parent():
    """The parent has rendered already (earlier tests did): forked workers still render."""
    make("cheetah-run").reset(seed=0)
    envs = gym.make_vec("S2P/CheetahRun-v0", num_envs=2, vectorization_mode="async")
    observations, _ = envs.reset(seed=0)
    assert observations["pixels"].shape == (2, 64, 64, 3)
    observations, rewards, _, _, infos = envs.step(envs.action_space.sample())
    assert observations["state"].shape == (2, 17) and rewards.shape == (2,)
    assert infos["physics"].shape == (2, 18)
    assert not np.array_equal(observations["state"][0], observations["state"][1])
    assert observations["pixels"][0].std() > 0
    envs.close()


def test_register_envs_forms():
    gym.register_envs(s2p_gym)
    assert all(spec.env_id in gym.registry for spec in TASKS.values())
    assert gym.spec("S2P/CheetahRun-v0").max_episode_steps == 250


def test_import_is_cheap_and_module_prefix_works():
    """A fresh interpreter: importing registers ids without dm_control or torch; making an env
    through the ``module:id`` form imports dm_control but still not torch."""
    code = (
        "import sys, gymnasium as gym\n"
        "import s2p_gym\n"
        "assert 'dm_control' not in sys.modules and 'torch' not in sys.modules\n"
        "env = gym.make('s2p_gym:S2P/CheetahRun-v0')\n"
        "env.reset(seed=0)\n"
        "assert 'torch' not in sys.modules, 'making a real env imported torch'\n"
        "print('ok')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("ok")
