"""The pretrained zoo and the synthetic envs by id, on tiny untrained models."""

import functools
import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from safetensors import safe_open
from tiny_models import tiny_dynamics, tiny_generator

from s2p_gym import zoo
from s2p_gym.cli import main
from s2p_gym.envs import register_envs
from s2p_gym.envs.reset_starts import reset_starts
from s2p_gym.tasks import get_task
from s2p_gym.zoo import export

TASK, SIZE = "reacher-easy", 16
SPEC = get_task(TASK)
CARD = {
    "dataset": "s2p/reacher-easy-random",
    "generator": {
        "steps": 3,
        "held_out": {
            "episode": {
                "psnr": 20.0,
                "ssim": 0.5,
                "copy_prev_psnr": 25.0,
                "copy_prev_ssim": 0.9,
                "body_psnr": 15.0,
                "body_ssim": 0.4,
                "copy_prev_body_psnr": 12.0,
                "copy_prev_body_ssim": 0.3,
            }
        },
    },  # fmt: skip
}


@pytest.fixture
def own_zoo(tmp_path, monkeypatch):
    """A zoo folder of this test's own, holding a reacher-easy entry of tiny models."""
    generator, dynamics = tiny_generator(SPEC.state_dim, SIZE), tiny_dynamics(SPEC.state_dim, 2)
    generator.save(tmp_path / "generator")
    dynamics.save(tmp_path / "dynamics")
    root = tmp_path / "zoo"
    entry = export.export_entry(TASK, tmp_path / "generator", tmp_path / "dynamics", CARD, root)
    monkeypatch.setenv(zoo.ZOO_PATH_VARIABLE, str(root))
    register_envs()
    return entry, generator, dynamics


def test_an_entry_stores_float16_weights_that_load_as_the_models(own_zoo, tmp_path):
    entry, generator, dynamics = own_zoo
    assert zoo.entries()[TASK] == entry and zoo.has_entry(TASK)
    with safe_open(str(entry.folder / "generator.safetensors"), "pt") as weights:
        dtypes = {weights.get_tensor(name).dtype for name in weights.keys()}  # noqa: SIM118
    assert torch.float16 in dtypes
    loaded = entry.load_generator()
    states = torch.randn(2, SPEC.state_dim)
    previous = torch.rand(2, 3, SIZE, SIZE) * 2 - 1
    with torch.no_grad():
        np.testing.assert_allclose(loaded(states, previous), generator(states, previous), atol=2e-2)
    saved = entry.load_dynamics().state_dict()
    for name, value in dynamics.state_dict().items():
        np.testing.assert_allclose(saved[name], value, rtol=1e-3, atol=1e-3, err_msg=name)
    assert entry.card["dataset"] == CARD["dataset"] and entry.card["task"] == TASK
    with pytest.raises(FileExistsError, match="force"):
        export.export_entry(
            TASK, tmp_path / "generator", tmp_path / "dynamics", CARD, entry.folder.parent
        )


def test_missing_entry_names_what_to_do(own_zoo):
    with pytest.raises(KeyError, match="s2p-gym zoo export"):
        zoo.entry("cheetah-jump")  # a zero-shot task: never an entry of its own


def test_reset_starts_are_the_real_envs_resets():
    starts = reset_starts(TASK, SIZE, count=3, seed=7)
    env = gym.make(SPEC.env_id, image_size=SIZE)
    obs, _ = env.reset(seed=8)
    np.testing.assert_array_equal(starts.frames[1], obs["pixels"])
    np.testing.assert_array_equal(starts.states[1], obs["state"])
    assert starts.actions.shape == (0, 2) and list(starts.episode_start) == [0, 1, 2]


def test_synthetic_env_by_id_needs_no_arguments_and_batches(own_zoo):
    env = gym.make(SPEC.synthetic_env_id, reset_starts=4)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    starts = reset_starts(TASK, SIZE, count=4)
    np.testing.assert_array_equal(obs["pixels"], starts.frames[info["start_frame"]])
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs["pixels"].shape == (SIZE, SIZE, 3) and np.isfinite(reward)
    assert env.unwrapped.imagination.penalty == SPEC.uncertainty_penalty
    vector = gym.make_vec(SPEC.synthetic_env_id, num_envs=8, reset_starts=4)
    batch, _ = vector.reset(seed=0)
    assert batch["pixels"].shape == (8, SIZE, SIZE, 3)
    assert vector.step(vector.action_space.sample())[0]["state"].shape == (8, SPEC.state_dim)


def test_cheetah_jump_by_id_runs_cheetah_runs_models_with_the_jump_reward(tmp_path, monkeypatch):
    from s2p_gym.envs.cheetah_jump import jump_reward_from_states

    run = get_task("cheetah-run")
    tiny_generator(run.state_dim, SIZE).save(tmp_path / "generator")
    tiny_dynamics(run.state_dim, 6).save(tmp_path / "dynamics")
    root = tmp_path / "zoo"
    export.export_entry(run.name, tmp_path / "generator", tmp_path / "dynamics", CARD, root)
    monkeypatch.setenv(zoo.ZOO_PATH_VARIABLE, str(root))
    register_envs()
    jump = get_task("cheetah-jump")
    env = gym.make(jump.synthetic_env_id, reset_starts=2)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    initial = obs["state"]
    for _ in range(3):
        obs, reward, _, _, info = env.step(env.action_space.sample())
        expected = jump_reward_from_states(obs["state"][None], initial[None])[0]
        assert info["raw_reward"] == pytest.approx(float(expected))
        penalty = jump.uncertainty_penalty * info["uncertainty"]
        assert reward == pytest.approx(info["raw_reward"] - penalty, abs=1e-5)


def test_zoo_list_prints_each_entry(own_zoo, capsys):
    assert main(["zoo", "list"]) == 0
    line = [row for row in capsys.readouterr().out.splitlines() if row.startswith(TASK)][0]
    assert "20.00 / 0.500 [15.00 / 0.400]" in line and "25.00 / 0.900 [12.00 / 0.300]" in line
    assert main(["zoo", "list", "--markdown"]) == 0
    row = [row for row in capsys.readouterr().out.splitlines() if row.startswith(f"| {TASK}")][0]
    assert "| 20.00 / 0.500 [15.00 / 0.400] | 25.00 / 0.900 [12.00 / 0.300] |" in row


def test_a_floor_map_entry_lists_the_figures_of_the_camera_tracked_from_the_states(
    tmp_path, monkeypatch, capsys
):
    figures = CARD["generator"]["held_out"]["episode"] | {
        "tracked_psnr": 19.0, "tracked_ssim": 0.45,
        "tracked_body_psnr": 14.0, "tracked_body_ssim": 0.35,
    }  # fmt: skip
    evaluation = tmp_path / "evaluation.json"
    evaluation.write_text(json.dumps({"episode": figures, "episodes": 5}))
    assert export._scores(json.loads(evaluation.read_text()))["episode"] == figures
    tiny_generator(SPEC.state_dim, SIZE).save(tmp_path / "generator")
    tiny_dynamics(SPEC.state_dim, 2).save(tmp_path / "dynamics")
    card = {**CARD, "generator": {"steps": 3, "held_out": {"episode": figures}}}
    export.export_entry(TASK, tmp_path / "generator", tmp_path / "dynamics", card, tmp_path / "z")
    monkeypatch.setenv(zoo.ZOO_PATH_VARIABLE, str(tmp_path / "z"))
    tracked = "camera tracked from the states 19.00 / 0.450 [14.00 / 0.350]"
    assert main(["zoo", "list"]) == 0
    line = [row for row in capsys.readouterr().out.splitlines() if row.startswith(TASK)][0]
    assert f"20.00 / 0.500 [15.00 / 0.400]; {tracked} (25.00" in line
    assert main(["zoo", "list", "--markdown"]) == 0
    assert f"; {tracked} | 25.00 / 0.900" in capsys.readouterr().out


def test_zoo_list_flags_an_entry_whose_data_builds_otherwise_today(tmp_path, monkeypatch, capsys):
    from s2p_gym.data.build import default_build_identity

    today = default_build_identity("reacher-easy-mixed")
    assert today["dataset_id"] == "s2p/reacher-easy-mixed-v0" and today["policy_sha256"]
    stale = today | {"policy_sha256": "0" * 64}
    card = CARD | {"dataset": "s2p/reacher-easy-mixed", "dataset_build": today}
    card["dynamics"] = {"dataset": "s2p/reacher-easy-mixed", "dataset_build": stale}
    tiny_generator(SPEC.state_dim, SIZE).save(tmp_path / "generator")
    tiny_dynamics(SPEC.state_dim, 2).save(tmp_path / "dynamics")
    root = tmp_path / "zoo"
    entry = export.export_entry(TASK, tmp_path / "generator", tmp_path / "dynamics", card, root)
    monkeypatch.setenv(zoo.ZOO_PATH_VARIABLE, str(root))
    assert entry.data_drift() == [
        "dynamics: s2p/reacher-easy-mixed-v0 builds today with other policy_sha256"
    ]
    assert main(["zoo", "list"]) == 0
    assert "data drift: dynamics: s2p/reacher-easy-mixed-v0" in capsys.readouterr().out
    card["dynamics"]["dataset_build"] = today
    entry = export.export_entry(
        TASK, tmp_path / "generator", tmp_path / "dynamics", card, root, True
    )
    assert entry.data_drift() == []
    del card["dataset_build"]
    entry = export.export_entry(
        TASK, tmp_path / "generator", tmp_path / "dynamics", card, root, True
    )
    assert entry.data_drift() == ["generator: the build of s2p/reacher-easy-mixed is unrecorded"]


def test_zoo_list_names_the_old_version_an_entry_was_trained_on(tmp_path, monkeypatch, capsys):
    from s2p_gym.data.build import default_build_identity
    from s2p_gym.data.versions import VERSIONS

    cartpole = get_task("cartpole-swingup")
    today = default_build_identity("cartpole-swingup-mixed")
    assert today["dataset_id"] == "s2p/cartpole-swingup-mixed-v1"
    first = VERSIONS["cartpole-swingup-mixed"][0]
    old = today | {
        "dataset_id": "s2p/cartpole-swingup-mixed-v0",
        "policy_sha256": first.policy_sha256,
    }
    # Recorded before the version bump: today's policy (v1's bytes) under the id -v0.
    before_bump = today | {"dataset_id": "s2p/cartpole-swingup-mixed-v0"}
    card = CARD | {"dataset": "s2p/cartpole-swingup-mixed", "dataset_build": old}
    card["dynamics"] = {"dataset": "s2p/cartpole-swingup-mixed", "dataset_build": before_bump}
    tiny_generator(cartpole.state_dim, SIZE).save(tmp_path / "generator")
    tiny_dynamics(cartpole.state_dim, 1).save(tmp_path / "dynamics")
    root = tmp_path / "zoo"
    entry = export.export_entry(
        cartpole.name, tmp_path / "generator", tmp_path / "dynamics", card, root
    )
    monkeypatch.setenv(zoo.ZOO_PATH_VARIABLE, str(root))
    assert entry.data_drift() == [
        "generator: trained on s2p/cartpole-swingup-mixed-v0, an old version (behaviour "
        f"policy: {first.policy}); today's build is s2p/cartpole-swingup-mixed-v1"
    ]
    assert main(["zoo", "list"]) == 0
    out = capsys.readouterr().out
    line = [row for row in out.splitlines() if row.startswith(cartpole.name)][0]
    assert "s2p/cartpole-swingup-mixed-v0" in line
    assert "data drift: generator: trained on s2p/cartpole-swingup-mixed-v0, an old version" in out
    # Every shipped entry was trained on the build `datasets build` makes today, except
    # walker-run's, trained on -v1 (datasets/README.md#versions): `zoo list` says so.
    for shipped in zoo.SHIPPED.glob("*/card.json"):
        drift = zoo.ZooEntry(shipped.parent.name, shipped.parent).data_drift()
        if shipped.parent.name == "walker-run":
            assert drift and all("walker-run-mixed-v1, an old version" in line for line in drift)
        else:
            assert drift == [], shipped


def test_an_export_records_the_local_build_of_the_training_data(tmp_path, monkeypatch):
    from s2p_gym.data.build import (
        BuildConfig,
        build_dataset,
        build_identity,
        default_build_identity,
        local_card,
    )

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    assert export.local_build_identity("s2p/reacher-easy-random") is None  # not built here
    build_dataset(BuildConfig(name="reacher-easy-random", steps=250, image_size=SIZE, seed=3))
    recorded = export.local_build_identity("s2p/reacher-easy-random")
    assert recorded == build_identity(local_card("s2p/reacher-easy-random-v0"))
    assert recorded["seed"] == 3 and recorded["steps"] == 250 and recorded["image_size"] == SIZE
    today = default_build_identity("reacher-easy-random")
    assert today["policy_sha256"] is None and today["steps"] == 50_000
    assert {key for key in today if today[key] != recorded[key]} == {"seed", "steps", "image_size"}


def test_an_entry_can_draw_with_a_sibling_entrys_generator(tmp_path, monkeypatch):
    walk, run = get_task("walker-walk"), get_task("walker-run")
    tiny_generator(walk.state_dim, SIZE).save(tmp_path / "generator")
    tiny_dynamics(walk.state_dim, 6).save(tmp_path / "dynamics")
    (tmp_path / "dynamics" / "split.json").write_text(
        json.dumps({"dataset": "s2p/walker-run-mixed"})
    )
    (tmp_path / "dynamics" / "evaluation.json").write_text(json.dumps({"horizons": {}}))
    root = tmp_path / "zoo"
    card = CARD | {"dataset": "s2p/walker-walk-random"}
    shared = export.export_entry(
        walk.name, tmp_path / "generator", tmp_path / "dynamics", card, root
    )
    evaluation = tmp_path / "evaluation.json"
    figures = {"psnr": 21.0, "ssim": 0.8, "copy_prev_psnr": 20.0, "copy_prev_ssim": 0.7}
    evaluation.write_text(json.dumps({"episode": figures, "dataset": "s2p/walker-run-mixed"}))
    unseen = tmp_path / "unseen.json"
    unseen.write_text(json.dumps({"episode": figures, "dataset": "s2p/walker-run-expert"}))
    run_card = export.card_from_runs(shared.folder, tmp_path / "dynamics", evaluation, (unseen,))
    assert run_card["dataset"] == "s2p/walker-walk-random"  # the generator's training data
    assert run_card["generator"]["steps"] == 3 and run_card["generator"]["held_out"]["episode"]
    assert run_card["generator"]["unseen"]["s2p/walker-run-expert"]["episode"] == figures
    assert run_card["dynamics"]["dataset"] == "s2p/walker-run-mixed"
    entry = export.export_entry(
        run.name, shared.folder, tmp_path / "dynamics", run_card, root, share_generator=True
    )
    assert not (entry.folder / "generator.safetensors").exists()
    assert entry.generator_folder == shared.folder and entry.size_bytes < shared.size_bytes
    monkeypatch.setenv(zoo.ZOO_PATH_VARIABLE, str(root))
    register_envs()
    env = gym.make(run.synthetic_env_id, reset_starts=2)
    env.reset(seed=0)
    assert env.step(env.action_space.sample())[0]["pixels"].shape == (SIZE, SIZE, 3)
    with pytest.raises(ValueError, match="same zoo"):
        export.export_entry(
            run.name, shared.folder, tmp_path / "dynamics", run_card, tmp_path, True, True
        )


def test_zoo_score_records_unseen_episodes_on_the_card(own_zoo, tmp_path):
    entry, *_ = own_zoo
    figures = {"psnr": 30.0, "ssim": 0.9, "copy_prev_psnr": 25.0, "copy_prev_ssim": 0.8}
    paths = []
    for kind in ("random", "expert"):
        paths.append(tmp_path / f"{kind}.json")
        paths[-1].write_text(
            json.dumps({"episode": figures, "dataset": f"s2p/x-{kind}", "episodes": 5})
        )
    assert main(["zoo", "score", TASK, "--unseen", *map(str, paths)]) == 0
    unseen = entry.card["generator"]["unseen"]
    assert unseen["s2p/x-expert"] == {"episode": figures, "episodes": 5} and len(unseen) == 2
    assert entry.card["generator"]["held_out"] == CARD["generator"]["held_out"]


def test_card_from_runs_reads_the_figures_and_configs_of_the_runs(tmp_path):
    generator_run, dynamics_run = tmp_path / "generator", tmp_path / "dynamics"
    checkpoint = generator_run / "checkpoints" / "step_000000002"
    checkpoint.mkdir(parents=True)
    (checkpoint / "trainer.json").write_text(json.dumps({"config": {"lr": 1e-3}, "step": 2}))
    builds = [["mujoco==3.3.0"]]
    split = {"dataset": "s2p/reacher-easy-random", "trained_on_requirements": builds}
    (generator_run / "split.json").write_text(json.dumps(split))
    dynamics_run.mkdir()
    (dynamics_run / "evaluation.json").write_text(json.dumps({"horizons": {"1": {}}}))
    (dynamics_run / "summary.json").write_text(json.dumps({"config": {"seed": 3}}))
    (dynamics_run / "split.json").write_text(json.dumps({"dataset": "s2p/reacher-easy-random"}))
    evaluation = tmp_path / "evaluation.json"
    figures = {"psnr": 21.0, "ssim": 0.8, "copy_prev_psnr": 22.0, "copy_prev_ssim": 0.85}
    evaluation.write_text(json.dumps({"episode": figures, "horizon_1": figures, "episodes": 2}))
    card = export.card_from_runs(generator_run, dynamics_run, evaluation)
    assert card["generator"]["held_out"]["horizon_1"] == figures
    assert card["generator"]["steps"] == 2 and card["generator"]["training_config"] == {"lr": 1e-3}
    assert card["dataset"] == "s2p/reacher-easy-random" and card["simulator_versions"] == builds
    assert card["dynamics"]["training_config"] == {"seed": 3}
    assert card["dynamics"]["held_out"] == {"horizons": {"1": {}}}
    old = tmp_path / "old-generator"
    old.mkdir()
    (old / "trainer.json").write_text("{}")
    with pytest.raises(ValueError, match="before 0.1.0"):
        export.card_from_runs(old, dynamics_run, evaluation)


def test_augmented_ids_are_made_on_first_load_with_the_zoos_models(
    own_zoo, tmp_path, monkeypatch, tiny_recipes
):
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    tiny_recipes(steps=250, image_size=SIZE)
    augmented = minari.load_dataset("s2p/reacher-easy-random-s2p", download=True)
    assert augmented.spec.dataset_id == "s2p/reacher-easy-random-s2p-v0"
    assert minari.load_dataset("s2p/reacher-easy-random").total_steps == 250  # its source
    episode = next(augmented.iterate_episodes())
    assert episode.infos["synthetic"][-1] and episode.observations["pixels"].shape[1] == SIZE
    # A task whose models the zoo lacks (here none ship: only this test's zoo is looked in).
    monkeypatch.setattr(zoo, "SHIPPED", tmp_path / "nothing-shipped")
    with pytest.raises(FileNotFoundError, match="s2p-gym augment"):
        minari.load_dataset("s2p/finger-spin-random-s2p", download=True)


def test_zero_shot_ids_are_made_on_first_load_with_the_models_they_borrow(
    tmp_path, monkeypatch, tiny_recipes
):
    import minari

    root = tmp_path / "zoo"
    for task in ("walker-walk", "cheetah-run"):
        state_dim = get_task(task).state_dim
        tiny_generator(state_dim, SIZE).save(tmp_path / task / "generator")
        tiny_dynamics(state_dim, 6).save(tmp_path / task / "dynamics")  # both have 6 actions
        export.export_entry(
            task, tmp_path / task / "generator", tmp_path / task / "dynamics", CARD, root
        )
    monkeypatch.setattr(zoo, "SHIPPED", tmp_path / "nothing-shipped")
    monkeypatch.setenv(zoo.ZOO_PATH_VARIABLE, str(root))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    tiny_recipes(steps=250, image_size=SIZE)
    # walker-run's pixels drawn for its states by walker-walk's generator (section 4.4)
    walker = minari.load_dataset("s2p/walker-run-random-s2p", download=True)
    assert walker.spec.dataset_id == "s2p/walker-run-random-s2p-v0"
    states = minari.load_dataset("s2p/walker-run-random-states")  # built first, one episode
    assert walker.total_steps == states.total_steps == get_task("walker-run").episode_steps
    assert next(walker.iterate_episodes()).observations["pixels"].shape[1:] == (SIZE, SIZE, 3)
    # cheetah-run's data relabelled with the jump reward, then augmented with its models; a
    # tiny build never leaps the paper's 0.2 m that a rollout's start must clear, so any may
    from s2p_gym import zero_shot

    monkeypatch.setattr(
        zero_shot,
        "CheetahJumpConfig",
        functools.partial(zero_shot.CheetahJumpConfig, min_height=-1e9),
    )
    jump = minari.load_dataset("s2p/cheetah-jump-random-s2p", download=True)
    assert jump.spec.dataset_id == "s2p/cheetah-jump-random-s2p-v0"
    relabelled = minari.load_dataset("s2p/cheetah-jump-random")  # written beside it
    assert relabelled.total_steps == minari.load_dataset("s2p/cheetah-run-random").total_steps
    shutil.rmtree(root / "walker-walk")  # no walker-walk entry: the command is named
    with pytest.raises(FileNotFoundError, match="zero-shot walker-run"):
        minari.load_dataset("s2p/walker-run-expert-s2p", download=True)


def test_demo_takes_the_zoos_models_by_default(own_zoo, tmp_path):
    tiny_demo = ["--episodes", "2", "--image-size", str(SIZE), "--augment-transitions", "8"]
    tiny_demo += ["--rollout-steps", "3", "--vector-envs", "4", "--throughput-steps", "4"]
    tiny_demo += ["--evaluation-episodes", "1"]
    assert main(["demo", "--out", str(tmp_path / "demo"), *tiny_demo]) == 0
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert report["models"] == {"dynamics": "zoo", "generator": "zoo"}
    evaluation = json.loads((tmp_path / "demo" / "generator_evaluation.json").read_text())
    assert evaluation["episodes"] == 1  # --evaluation-episodes
    assert (
        "generator" not in report["stage_seconds"]
        and not (tmp_path / "demo" / "generator").exists()
    )
    assert report["synthetic_fastest_mode"] in report["synthetic_steps_per_s_by_mode"]
    assert set(report["dynamics_state_rmse"]) == {"1", "5"} or set(
        report["dynamics_state_rmse"]
    ) == {1, 5}


def test_an_entry_keeps_a_pose_generators_keypoint_network(tmp_path):
    pose = {"pose_maps": True, "body_geoms": 4, "image_encoder": True, "image_skips": True}
    generator = tiny_generator(SPEC.state_dim, SIZE, **pose)
    generator.keypoints.set_radius(np.full(4, 0.1))
    generator.save(tmp_path / "generator")
    tiny_dynamics(SPEC.state_dim, 2).save(tmp_path / "dynamics")
    entry = export.export_entry(TASK, tmp_path / "generator", tmp_path / "dynamics", CARD, tmp_path)
    loaded = entry.load_generator()
    states = torch.randn(3, SPEC.state_dim)
    with torch.no_grad():
        ends, saved_ends = generator.keypoints(states), loaded.keypoints(states)
    # float16 weights move the predicted body parts by well under a pixel.
    assert (ends - saved_ends).abs().max() * SIZE / 2 < 0.1
    torch.testing.assert_close(loaded.keypoints.radius, generator.keypoints.radius)


def test_the_shipped_entries_load_and_draw_frames_of_their_size():
    """Every entry that ships (package data) loads as the models its card describes."""
    shipped = [entry for entry in zoo.entries().values() if entry.folder.parent == zoo.SHIPPED]
    for entry in shipped:
        card, generator = entry.card, entry.load_generator()
        assert card["task"] == entry.task and card["why"]
        assert generator.config.state_dim == get_task(entry.task).state_dim
        assert entry.load_dynamics().config.state_dim == generator.config.state_dim
        assert set(card["generator"]["held_out"]["episode"]) >= {"psnr", "body_psnr"}
        assert entry.size_bytes < 20e6
