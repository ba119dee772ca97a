import numpy as np
import pytest

from s2p_gym.envs.pixel_env import load_dm_control_env
from s2p_gym.tasks import TASKS, get_task, normalized_score, task_for_env_id

# State sizes and episode lengths as printed in the S2P paper's appendix.
PAPER_STATE_DIMS = {
    "cheetah-run": 17,
    "walker-walk": 24,
    "walker-run": 24,
    "ball-in-cup-catch": 8,
    "cartpole-swingup": 5,
    "reacher-easy": 6,
    "finger-spin": 9,
    "cheetah-jump": 17,
}
PAPER_EPISODE_STEPS = {
    "cheetah-run": 250,
    "walker-walk": 500,
    "walker-run": 500,
    "ball-in-cup-catch": 250,
    "cartpole-swingup": 125,
    "reacher-easy": 250,
    "finger-spin": 500,
    "cheetah-jump": 250,
}


def test_table_covers_the_paper_tasks():
    assert set(TASKS) == set(PAPER_STATE_DIMS)
    for name, spec in TASKS.items():
        assert spec.state_dim == PAPER_STATE_DIMS[name]
        assert spec.episode_steps == PAPER_EPISODE_STEPS[name]


def test_state_layout_matches_dm_control(task_name):
    """The table's layout is the suite's observation spec, in the suite's order."""
    spec = get_task(task_name)
    dm_env = load_dm_control_env(spec)
    observation_spec = dm_env.observation_spec()
    suite_layout = tuple(
        (key, int(np.prod(value.shape, dtype=int))) for key, value in observation_spec.items()
    )
    assert spec.state_layout == suite_layout


def test_episode_steps_are_the_suite_time_limit_over_the_repeat(task_name):
    """Every task runs the suite's 1000 control steps: policy steps x repeat = 1000."""
    spec = get_task(task_name)
    assert spec.episode_steps * spec.action_repeat == 1000


def test_normalized_score_reference_points():
    spec = get_task("reacher-easy")
    assert normalized_score("reacher-easy", spec.random_score) == pytest.approx(0.0)
    assert normalized_score(spec, spec.expert_score) == pytest.approx(100.0)
    midpoint = (spec.random_score + spec.expert_score) / 2
    assert normalized_score(spec, midpoint) == pytest.approx(50.0)


def test_zero_shot_jump_has_no_normalisation():
    with pytest.raises(ValueError, match="no expert/random reference"):
        normalized_score("cheetah-jump", 10.0)


def test_lookup_errors_name_the_known_tasks():
    with pytest.raises(KeyError, match="cheetah-run"):
        get_task("cheetah-walk")
    with pytest.raises(KeyError, match="S2P/CheetahRun-v0"):
        task_for_env_id("S2P/Nope-v0")
    assert task_for_env_id("S2P/WalkerWalk-v0").name == "walker-walk"


def test_unbounded_angles_are_the_states_hinges_without_a_range(task_name):
    """Turning each hinge without a joint range moves exactly the places the table names, by
    as much as it turned (so the sine/cosine targets see the angle itself)."""
    spec = get_task(task_name)
    dm_env = load_dm_control_env(spec)
    dm_env.reset()
    physics, model = dm_env.physics, dm_env.physics.model

    def flat_state() -> np.ndarray:
        observation = dm_env.task.get_observation(physics)
        return np.concatenate([np.ravel(value) for value in observation.values()])

    before = flat_state()
    turned: list[int] = []
    for joint in range(model.njnt):
        if model.jnt_type[joint] != 3 or model.jnt_limited[joint]:  # 3: mjJNT_HINGE
            continue
        address = model.jnt_qposadr[joint]
        physics.data.qpos[address] += 0.1
        physics.forward()
        after = flat_state()
        physics.data.qpos[address] -= 0.1
        physics.forward()
        turned += np.flatnonzero(np.isclose(after - before, 0.1, atol=1e-9)).tolist()
    assert tuple(sorted(turned)) == spec.unbounded_angles
