import dataclasses
import importlib.metadata
import json
import os
import shutil
from pathlib import Path

import minari
import numpy as np
import pytest
import torch

import s2p_gym
from s2p_gym.data import build as build_module
from s2p_gym.data import versions
from s2p_gym.data.behaviour import (
    SHIPPED_POLICIES,
    actor_policy,
    mixed_components,
    policy_folder,
    policy_identity,
    snapshot_weights,
)
from s2p_gym.data.build import (
    BuildConfig,
    build_dataset,
    build_target,
    dataset_cards_markdown,
    list_datasets,
    local_card,
    task_of_dataset,
)
from s2p_gym.data.ids import FORM, DatasetId
from s2p_gym.data.loader import load_offline_data
from s2p_gym.data.minari_ids import refuse_unbuildable, resolve_dataset_id
from s2p_gym.data.versions import DatasetVersion, UnbuildableVersionError
from s2p_gym.models.actor_critic import Actor, save_actor
from s2p_gym.tasks import TASKS, get_task
from s2p_gym.zoo.export import local_build_identity


@pytest.fixture(autouse=True)
def minari_root(tmp_path, monkeypatch):
    """Every test builds into its own MINARI_DATASETS_PATH."""
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.fixture
def policies(tmp_path):
    """A policy folder for cartpole-swingup shaped like `s2p-gym train sac` leaves it."""
    spec = get_task("cartpole-swingup")
    folder = tmp_path / "policies" / spec.name
    torch.manual_seed(0)
    snapshot_steps = [100, 200, 300]
    for step in snapshot_steps:
        save_actor(Actor(spec.state_dim, 1, 16), folder / f"snapshot_{step:07d}", {"step": step})
    save_actor(Actor(spec.state_dim, 1, 16), folder / "expert", {"step": 400})
    card = {"snapshot_steps": snapshot_steps, "learning_starts": 100, "total_steps": 400}
    (folder / "card.json").write_text(json.dumps(card))
    return folder.parent


def tiny(name: str, **overrides) -> BuildConfig:
    return BuildConfig(name=name, steps=overrides.pop("steps", 200), **overrides)


def test_versioned_and_versionless_ids_load(minari_root):
    card = build_dataset(tiny("cartpole-swingup-random"))
    assert card["steps"] == 250 and card["episodes"] == 2  # rounded up to whole episodes
    assert card["policy"] is None  # uniform random actions: no policy to name
    # The simulator's versions travel with the data (another MuJoCo gives other episodes), also
    # as Minari requirements, which recover_environment() checks against what is installed.
    installed = {name: importlib.metadata.version(name) for name in ("mujoco", "dm-control")}
    assert card["simulator_versions"] == installed
    versioned = minari.load_dataset("s2p/cartpole-swingup-random-v0")
    assert {f"{name}=={version}" for name, version in installed.items()} <= set(
        versioned.storage.metadata["requirements"]
    )
    plain = minari.load_dataset("s2p/cartpole-swingup-random")
    assert versioned.total_steps == plain.total_steps == 250
    assert plain.spec.dataset_id == "s2p/cartpole-swingup-random-v0"
    episode = next(plain.iterate_episodes())
    assert episode.observations["pixels"].dtype == np.uint8
    assert episode.observations["pixels"].shape == (126, 64, 64, 3)
    assert [c["dataset_id"] for c in list_datasets()] == ["s2p/cartpole-swingup-random-v0"]
    table = dataset_cards_markdown(list_datasets())
    assert "`s2p/cartpole-swingup-random-v0` | 2 | 250 |" in table
    # Minari's own listing still works (a version-less folder would crash it).
    assert list(minari.list_local_datasets()) == ["s2p/cartpole-swingup-random-v0"]


def test_versionless_ids_resolve_to_the_newest_version(tmp_path):
    for version in (0, 2, 1):
        (tmp_path / "s2p" / f"walker-walk-mixed-v{version}" / "data").mkdir(parents=True)
    (tmp_path / "s2p" / "walker-walk-mixed-expert-v7" / "data").mkdir(parents=True)
    assert resolve_dataset_id("s2p/walker-walk-mixed", tmp_path) == "s2p/walker-walk-mixed-v2"
    assert resolve_dataset_id("s2p/walker-walk-mixed-v1", tmp_path) == "s2p/walker-walk-mixed-v1"
    assert resolve_dataset_id("D4RL/door/human", tmp_path) == "D4RL/door/human"
    with pytest.raises(FileNotFoundError, match="s2p-gym datasets build reacher-easy-random"):
        resolve_dataset_id("s2p/reacher-easy-random", tmp_path)


def test_pixels_are_lossless_renders_of_the_stored_physics():
    build_dataset(tiny("reacher-easy-random", steps=250))
    dataset = minari.load_dataset("s2p/reacher-easy-random")
    env = dataset.recover_environment()
    episode = next(dataset.iterate_episodes())
    for t in range(0, 251, 25):
        frame = env.unwrapped.render_physics_state(
            episode.infos["physics"][t], episode.infos["scene"][t]
        )
        assert frame.tobytes() == episode.observations["pixels"][t].tobytes()


def test_frames_rerender_in_a_recovered_env():
    """A never-reset env from recover_environment() re-renders the stored frames exactly;
    finger-spin changes its model at the first reset (test_envs checks every task's env)."""
    build_dataset(tiny("finger-spin-random", steps=1))
    dataset = minari.load_dataset("s2p/finger-spin-random")
    episode = next(dataset.iterate_episodes())
    env = dataset.recover_environment().unwrapped
    for t in (0, 7, len(episode.rewards)):
        frame = env.render_physics_state(episode.infos["physics"][t], episode.infos["scene"][t])
        assert frame.tobytes() == episode.observations["pixels"][t].tobytes()


def test_bad_image_size_fails_before_collection():
    with pytest.raises(ValueError, match="image_size"):
        build_dataset(tiny("cartpole-swingup-random", image_size=8))


def test_normalised_score_uses_the_paper_reference():
    build_dataset(tiny("cartpole-swingup-random"))
    dataset = minari.load_dataset("s2p/cartpole-swingup-random")
    spec = get_task("cartpole-swingup")
    scores = minari.get_normalized_score(dataset, np.array([spec.random_score, spec.expert_score]))
    np.testing.assert_allclose(scores, [0.0, 1.0])


def test_failed_build_leaves_nothing(minari_root, monkeypatch):
    calls = []
    original = build_module._episode_buffer

    def fail_on_second(episode):
        calls.append(episode["id"])
        if len(calls) == 2:
            raise KeyboardInterrupt
        return original(episode)

    monkeypatch.setattr(build_module, "_episode_buffer", fail_on_second)
    with pytest.raises(KeyboardInterrupt):
        build_dataset(tiny("cartpole-swingup-random"))
    assert list(minari_root.iterdir()) == []  # no dataset, no staging folder
    with pytest.raises(FileNotFoundError):
        minari.load_dataset("s2p/cartpole-swingup-random")


def test_existing_dataset_needs_force_and_builds_are_reproducible(tmp_path, monkeypatch):
    build_dataset(tiny("cartpole-swingup-random", seed=3))
    first = list(minari.load_dataset("s2p/cartpole-swingup-random").iterate_episodes())
    with pytest.raises(FileExistsError, match="--force"):
        build_dataset(tiny("cartpole-swingup-random", seed=3))
    build_dataset(tiny("cartpole-swingup-random", seed=3, force=True))
    again = list(minari.load_dataset("s2p/cartpole-swingup-random").iterate_episodes())
    # Two workers elsewhere, same seed: the same bytes.
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "other"))
    build_dataset(tiny("cartpole-swingup-random", seed=3, workers=2))
    parallel = list(minari.load_dataset("s2p/cartpole-swingup-random").iterate_episodes())
    build_dataset(tiny("cartpole-swingup-random", seed=4, steps=1, force=True))
    other_seed = next(minari.load_dataset("s2p/cartpole-swingup-random").iterate_episodes())
    # Every episode (the second ran on the other worker), observations, actions and infos.
    for episodes in (again, parallel):
        assert len(episodes) == len(first) == 2
        for episode, reference in zip(episodes, first, strict=True):
            assert (
                episode.observations["pixels"].tobytes()
                == reference.observations["pixels"].tobytes()
            )
            np.testing.assert_array_equal(episode.actions, reference.actions)
            np.testing.assert_array_equal(episode.infos["physics"], reference.infos["physics"])
    assert not np.array_equal(other_seed.actions, first[0].actions)


def test_loader_transitions_line_up():
    build_dataset(tiny("cartpole-swingup-random"))
    data = load_offline_data("s2p/cartpole-swingup-random", progress=False)
    assert len(data) == 250 and data.frames.shape == (252, 64, 64, 3)
    # Every frame is stored once: the raw pixel bytes of the T+1 observations per episode.
    assert data.frames.nbytes == 252 * 64 * 64 * 3
    batch = data.batch(np.arange(len(data)), frame_stack=3)
    inside = ~data.timeouts[:-1]
    np.testing.assert_array_equal(batch["next_state"][:-1][inside], batch["state"][1:][inside])
    np.testing.assert_array_equal(batch["next_pixels"][:-1][inside], batch["pixels"][1:][inside])
    # Newest frame last in the stack; the history repeats the first frame at episode start.
    np.testing.assert_array_equal(
        batch["pixels"][:, 6:].transpose(0, 2, 3, 1), data.frames[data.obs_index]
    )
    second_episode_start = 125
    first_stack = batch["pixels"][second_episode_start]
    for k in range(3):
        np.testing.assert_array_equal(
            first_stack[3 * k : 3 * k + 3].transpose(1, 2, 0), data.frames[126]
        )
    sampled = data.sample(32, np.random.default_rng(0))
    assert sampled["pixels"].shape == (32, 9, 64, 64)


def test_mixed_and_expert_builds(policies, monkeypatch):
    # One worker collects in this process: no process starts (a plain script needs no
    # __main__ guard), and the worker's single torch thread does not stay behind.
    def no_process(*_):
        raise AssertionError("a one-worker build started a process")

    monkeypatch.setattr("s2p_gym.executors.multiprocessing.get_context", no_process)
    torch.set_num_threads(2)
    mixed = build_dataset(tiny("cartpole-swingup-mixed", steps=500, policies=str(policies)))
    assert torch.get_num_threads() == 2
    components, weights = mixed_components(policies / "cartpole-swingup")
    assert set(mixed["behaviour_episodes"]) <= {c or "random" for c in components}
    assert weights.sum() == pytest.approx(1.0)
    expert = build_dataset(tiny("cartpole-swingup-expert", policies=str(policies)))
    assert expert["behaviour_episodes"] == {"expert": 2}
    # A version-less name writes the current version, whatever policies sampled it.
    assert mixed["dataset_id"] == "s2p/cartpole-swingup-mixed-v1"
    assert minari.load_dataset("s2p/cartpole-swingup-expert").total_steps == 250
    # The cards tell which policies sampled them: retrained weights, another identity.
    folder = policies / "cartpole-swingup"
    assert mixed["policy"] == expert["policy"] == policy_identity(folder)
    assert expert["policy"]["total_steps"] == 400
    torch.manual_seed(1)
    stem = folder / "snapshot_0000100"
    save_actor(Actor(get_task("cartpole-swingup").state_dim, 1, 16), stem, {"step": 100})
    assert policy_identity(folder)["weights_sha256"] != expert["policy"]["weights_sha256"]


def test_missing_policies_say_how_to_train(tmp_path):
    with pytest.raises(FileNotFoundError, match="s2p-gym train sac"):
        build_dataset(tiny("cartpole-swingup-expert", policies=str(tmp_path / "none")))


def test_states_only_dataset():
    build_dataset(tiny("cartpole-swingup-random", states_only=True))
    data = load_offline_data("s2p/cartpole-swingup-random-states", progress=False)
    assert data.frames is None and data.states.shape == (252, 5)
    assert "pixels" not in data.sample(4, np.random.default_rng(0))


@pytest.mark.parametrize("name", ["cheetah-walk-random", "reacher-easy-best", "random"])
def test_bad_names(name):
    with pytest.raises(ValueError, match="<task>-<kind>"):
        build_dataset(tiny(name))


@pytest.mark.parametrize(
    "name", ["walker-walk-mixed-states", "walker-walk-mixed-s2p", "walker-walk-mixed-s2p-v1"]
)
def test_build_takes_a_plain_task_and_kind(name):
    with pytest.raises(ValueError, match="takes <task>-<kind>.*--states-only"):
        build_target(tiny(name))
    states = build_target(tiny("walker-walk-mixed", states_only=True))
    assert str(states) == "s2p/walker-walk-mixed-states-v1"  # the pixel build's version
    assert str(build_target(tiny("walker-walk-mixed-v1"))) == "s2p/walker-walk-mixed-v1"


def test_snapshot_weights_follow_the_replay_buffer():
    random_share, shares = snapshot_weights([1000, 4000, 7000], 1000, 10_000)
    assert random_share == pytest.approx(0.1)
    np.testing.assert_allclose(shares, [0.3, 0.3, 0.3])


def test_cli_build_and_list(capsys):
    from s2p_gym.cli import main

    assert main(["datasets", "list"]) == 0
    assert "No s2p datasets" in capsys.readouterr().out
    assert main(["datasets", "build", "cartpole-swingup-random", "--steps", "1"]) == 0
    assert "s2p/cartpole-swingup-random-v0: 125 steps" in capsys.readouterr().out
    assert main(["datasets", "list", "--markdown"]) == 0
    assert "| `s2p/cartpole-swingup-random-v0` | 1 | 125 |" in capsys.readouterr().out


def test_a_relative_datasets_path_works(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", "relative/minari")
    card = build_dataset(tiny("cartpole-swingup-random", steps=10))
    assert (tmp_path / "relative/minari" / card["dataset_id"]).is_dir()
    assert minari.load_dataset("s2p/cartpole-swingup-random").total_steps == 125


# -- dataset ids ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("s2p/walker-walk-mixed-v0", DatasetId("walker-walk", "mixed", version=0)),
        ("s2p/ball-in-cup-catch-random", DatasetId("ball-in-cup-catch", "random")),
        ("reacher-easy-expert", DatasetId("reacher-easy", "expert")),
        # states only (`datasets build --states-only`), the zero-shot walker-run's input
        ("s2p/walker-run-mixed-states", DatasetId("walker-run", "mixed", states_only=True)),
        # augmented (`s2p-gym augment`)
        ("s2p/cheetah-run-mixed-s2p", DatasetId("cheetah-run", "mixed", augmented=True)),
        # zero-shot outputs: relabelled cheetah-jump, and both generated-pixel datasets
        ("s2p/cheetah-jump-mixed-v0", DatasetId("cheetah-jump", "mixed", version=0)),
        ("s2p/cheetah-jump-expert-s2p-v0", DatasetId("cheetah-jump", "expert", False, True, 0)),
        ("s2p/walker-run-mixed-s2p-v3", DatasetId("walker-run", "mixed", False, True, 3)),
    ],
)
def test_dataset_ids_parse_and_print_back(text, expected):
    parsed = DatasetId.parse(text)
    assert parsed == expected
    assert str(parsed) == (text if text.startswith("s2p/") else f"s2p/{text}")
    assert DatasetId.parse(str(parsed)) == parsed
    assert task_of_dataset(text).name == expected.task


def test_dataset_id_versions_names_and_folders():
    mixed = DatasetId.parse("s2p/cheetah-run-mixed-s2p")
    assert str(mixed.with_version(2)) == "s2p/cheetah-run-mixed-s2p-v2"
    assert mixed.with_version(2).with_version(None) == mixed
    assert mixed.name == "cheetah-run-mixed-s2p"
    for folder in ("runs/d100k/s2p/cheetah-run-mixed-v0", "runs/d100k/s2p/cheetah-run-mixed-v0/"):
        assert DatasetId.from_id_or_folder(folder) == DatasetId("cheetah-run", "mixed", version=0)
    assert DatasetId.from_id_or_folder(Path("s2p/walker-walk-expert")).kind == "expert"
    assert DatasetId.from_id_or_folder("s2p/walker-walk-expert") == DatasetId(
        "walker-walk", "expert"
    )


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("s2p/cheetah-walk-random", "'cheetah-walk' is not a task"),
        ("s2p/reacher-easy-best-v0", "'best' is not a kind"),
        ("random", "it names no task"),
        ("s2p/reacher-easy-random-vx", "'vx' is not a kind"),
        ("s2p/reacher-easy-random-s2p-states", "'s2p' is not a kind"),  # suffixes in order
        ("D4RL/door/human", "not in the 's2p' namespace"),
        ("other/reacher-easy-random", "not in the 's2p' namespace"),
    ],
)
def test_bad_dataset_ids_say_what_was_expected(text, problem):
    with pytest.raises(ValueError) as error:
        DatasetId.parse(text)
    message = str(error.value)
    assert problem in message and repr(text) in message and FORM in message
    assert "ball-in-cup-catch" in message and "random, mixed, expert" in message


def test_dataset_ids_are_checked_when_made_directly():
    with pytest.raises(ValueError, match="'walk' is not a task"):
        DatasetId("walk", "mixed")
    with pytest.raises(ValueError, match="'best' is not a kind"):
        DatasetId("walker-walk", "best")
    with pytest.raises(ValueError, match="version must be >= 0"):
        DatasetId("walker-walk", "mixed", version=-1)
    with pytest.raises(ValueError, match="version must be an integer"):
        DatasetId("walker-walk", "mixed", version="0")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("dataset_id", "command"),
    [
        ("s2p/reacher-easy-random-states", "datasets build reacher-easy-random --states-only`"),
        ("s2p/reacher-easy-random-s2p", "s2p-gym augment --dataset s2p/reacher-easy-random "),
        ("s2p/walker-run-mixed-s2p", "zero-shot walker-run --states-dataset "),
        ("s2p/cheetah-jump-mixed-s2p", "zero-shot cheetah-jump --dataset s2p/cheetah-run-mixed "),
        ("s2p/cheetah-jump-expert", "zero-shot cheetah-jump --dataset s2p/cheetah-run-expert "),
        ("s2p/my-augmentation", "s2p-gym augment --dataset ... "),  # augment --name: any id
    ],
)
def test_a_missing_dataset_names_the_command_that_makes_it(tmp_path, dataset_id, command):
    with pytest.raises(FileNotFoundError, match="Make it with") as error:
        resolve_dataset_id(dataset_id, tmp_path)
    assert command in str(error.value)


# -- shipped behaviour policies ------------------------------------------------------------------


def test_shipped_policies_are_package_data():
    """Every paper task with a dataset has a shipped policy inside the package, and every
    shipped file is declared as package data, so that a wheel carries it."""
    tomllib = pytest.importorskip("tomllib")
    package = Path(s2p_gym.__file__).parent
    assert SHIPPED_POLICIES.is_relative_to(package)
    for spec in TASKS.values():
        if spec.name != "cheetah-jump":  # relabelled cheetah-run data (zero_shot.py)
            folder = policy_folder(spec.name)
            assert (folder / "expert.safetensors").is_file() and (folder / "eval.csv").is_file()
    pyproject = tomllib.loads((package.parent / "pyproject.toml").read_text())
    declared = pyproject["tool"]["setuptools"]["package-data"]["s2p_gym.policies"]
    policies_package = package / "policies"
    shipped = [p for p in SHIPPED_POLICIES.rglob("*") if p.is_file()]
    assert shipped
    for path in shipped:
        relative = path.relative_to(policies_package)
        assert any(relative.match(pattern) for pattern in declared), relative


def test_a_shipped_expert_acts():
    act = actor_policy(policy_folder("reacher-easy") / "expert")
    action = act(np.zeros(get_task("reacher-easy").state_dim, np.float32), np.random.default_rng(0))
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)


def test_download_true_builds_a_missing_dataset_as_the_cli_does(
    minari_root, tmp_path, monkeypatch, tiny_recipes
):
    with pytest.raises(FileNotFoundError, match="download=True") as missing:
        minari.load_dataset("s2p/cartpole-swingup-random")
    assert "s2p-gym datasets build cartpole-swingup-random" in str(missing.value)
    # First load builds the version's recorded recipe, the paper's 50k steps; one episode
    # keeps the test short.
    tiny_recipes(steps=125)
    loaded = minari.load_dataset("s2p/cartpole-swingup-random", download=True)
    assert loaded.spec.dataset_id == "s2p/cartpole-swingup-random-v0"
    assert minari.load_dataset("s2p/cartpole-swingup-random-v0").total_steps == 125
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "cli"))
    build_dataset(BuildConfig(name="cartpole-swingup-random", steps=125))
    by_cli = minari.load_dataset("s2p/cartpole-swingup-random")
    for ours, theirs in zip(loaded.iterate_episodes(), by_cli.iterate_episodes(), strict=True):
        np.testing.assert_array_equal(ours.observations["pixels"], theirs.observations["pixels"])
        np.testing.assert_array_equal(ours.actions, theirs.actions)


def test_download_true_names_the_command_for_ids_that_need_models(
    minari_root, tmp_path, monkeypatch
):
    from s2p_gym import zoo

    # A task the zoo has no models for (with them, download=True augments: the test above);
    # here no zoo ships any.
    monkeypatch.setattr(zoo, "SHIPPED", tmp_path / "nothing-shipped")
    monkeypatch.delenv(zoo.ZOO_PATH_VARIABLE, raising=False)
    task = "finger-spin"
    with pytest.raises(FileNotFoundError, match=f"s2p-gym augment --dataset s2p/{task}-mixed"):
        minari.load_dataset(f"s2p/{task}-mixed-s2p", download=True)
    with pytest.raises(FileNotFoundError, match="zero-shot cheetah-jump"):
        minari.load_dataset("s2p/cheetah-jump-mixed", download=True)


def test_dead_builds_staging_folders_are_removed_and_only_those(minari_root):
    dead = minari_root / f"{build_module.STAGING_PREFIX}999999999-abcd1234"
    alive = minari_root / f"{build_module.STAGING_PREFIX}{os.getpid()}-abcd1234"
    unnamed = minari_root / f"{build_module.STAGING_PREFIX}abcd1234"  # no writer: not ours
    for folder in (dead, alive, unnamed):
        (folder / "s2p").mkdir(parents=True)
        (folder / "s2p" / "part.hdf5").write_bytes(b"x")
    assert list_datasets() == []
    assert not dead.exists()
    assert alive.exists() and unnamed.exists()


def test_a_dataset_id_without_its_namespace_names_the_one_meant():
    with pytest.raises(ValueError, match="pass 's2p/cheetah-run-mixed'"):
        load_offline_data("cheetah-run-mixed")


def test_frames_can_stay_on_disk_and_give_the_same_batches(tmp_path, tiny_cartpole):
    in_memory = load_offline_data("s2p/cartpole-swingup-random", progress=False)
    path = tmp_path / "frames" / "cartpole.npy"
    mapped = load_offline_data("s2p/cartpole-swingup-random", progress=False, frames_file=path)
    assert isinstance(mapped.frames_chw, np.memmap) and not mapped.frames_chw.flags.writeable
    expected = in_memory.sample(32, np.random.default_rng(7), frame_stack=3)
    batch = mapped.sample(32, np.random.default_rng(7), frame_stack=3)
    for key, value in expected.items():
        np.testing.assert_array_equal(batch[key], value, err_msg=key)
    # Written once for this build: a second load reuses the file.
    written = path.stat().st_mtime_ns
    again = load_offline_data("s2p/cartpole-swingup-random", progress=False, frames_file=path)
    assert path.stat().st_mtime_ns == written
    np.testing.assert_array_equal(again.frames_chw, in_memory.frames_chw)
    assert not list(path.parent.glob(".*partial"))
    # A rebuild of the same size under the same id (a new card) is mapped again, not reused.
    card = tiny_cartpole / "s2p" / "cartpole-swingup-random-v0" / "card.json"
    card.write_text(card.read_text().replace('"seed": 0', '"seed": 1'))
    load_offline_data("s2p/cartpole-swingup-random", progress=False, frames_file=path)
    assert path.stat().st_mtime_ns != written
    with pytest.raises(ValueError, match=r"\.npy"):
        load_offline_data("s2p/cartpole-swingup-random", frames_file=tmp_path / "f.bin")
    states_only = load_offline_data("s2p/cartpole-swingup-random", False, with_frames=False)
    assert states_only.frames_chw is None
    np.testing.assert_array_equal(states_only.states, in_memory.states)
    np.testing.assert_array_equal(states_only.rewards, in_memory.rewards)


# -- dataset versions ----------------------------------------------------------------------------

BUMPED = {
    f"{task}-{kind}"
    for task in ("cartpole-swingup", "cheetah-run", "finger-spin", "walker-run", "walker-walk")
    for kind in ("mixed", "expert")
}


def test_the_version_table_gives_each_dataset_its_current_version():
    """Each row's newest version is what `datasets build` makes today: its policy is the
    shipped one (a retrained policy without a new version fails here) and its recipe the
    build's defaults."""
    defaults = BuildConfig()
    for name, rows in versions.VERSIONS.items():
        assert [row.version for row in rows] == list(range(len(rows))), name
        current = rows[-1]
        assert versions.check_buildable(f"s2p/{name}") == current
        assert (current.steps, current.seed, current.image_size) == (
            defaults.steps,
            defaults.seed,
            defaults.image_size,
        )
        expected = 2 if name in ("walker-run-mixed", "walker-run-expert") else int(name in BUMPED)
        assert versions.current_version(name) == expected, name
    # States-only and augmented datasets follow their pixel build, cheetah-jump cheetah-run.
    for dataset in ("s2p/cheetah-run-mixed-states", "s2p/cheetah-run-mixed-s2p-v0"):
        assert versions.current_id(dataset) == dataset.removesuffix("-v0") + "-v1"
    assert versions.current_id("s2p/cheetah-jump-mixed-s2p") == "s2p/cheetah-jump-mixed-s2p-v1"
    assert versions.current_id("s2p/walker-run-random-states") == "s2p/walker-run-random-states-v0"


def test_a_build_writes_the_current_version_and_its_card_names_its_policy(minari_root, capsys):
    card = build_dataset(tiny("cartpole-swingup-expert", steps=1, image_size=16))
    assert card["dataset_id"] == "s2p/cartpole-swingup-expert-v1"
    current = versions.find_version("s2p/cartpole-swingup-expert")
    assert card["policy"]["weights_sha256"] == current.policy_sha256
    assert versions.version_of_card(card) == 1
    # A build from before the bump, when every build was -v0: the same bytes under v0's id.
    old = minari_root / "s2p" / "cartpole-swingup-expert-v0"
    shutil.copytree(minari_root / card["dataset_id"], old)
    (old / "card.json").write_text(
        json.dumps(card | {"dataset_id": str(old.relative_to(minari_root))})
    )
    with pytest.warns(UserWarning, match="holds the bytes of s2p/cartpole-swingup-expert-v1"):
        minari.load_dataset("s2p/cartpole-swingup-expert-v0")
    from s2p_gym.cli import main

    assert main(["datasets", "list"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert "holds v1's bytes" in next(line for line in listed if "expert-v0" in line)
    assert "bytes" not in next(line for line in listed if "expert-v1" in line)
    # A zoo export of models trained on it records the version its bytes are.
    shutil.rmtree(minari_root / card["dataset_id"])
    identity = local_build_identity("s2p/cartpole-swingup-expert")  # resolves to -v0
    assert identity["dataset_id"] == "s2p/cartpole-swingup-expert-v1"
    assert identity["recorded_as"] == "s2p/cartpole-swingup-expert-v0"


def test_an_old_version_that_no_longer_builds_is_refused_naming_the_current(policies, minari_root):
    for download in (False, True):
        with pytest.raises(UnbuildableVersionError) as error:
            minari.load_dataset("s2p/cartpole-swingup-mixed-v0", download=download)
        message = str(error.value)
        assert (
            "s2p/cartpole-swingup-mixed-v0 was built from a behaviour policy this package no "
            "longer ships" in message
        )
        assert versions.VERSIONS["cartpole-swingup-mixed"][0].policy_sha256 in message
        assert "use s2p/cartpole-swingup-mixed-v1" in message
    # Made from an old version: the augmented and states-only ids of it, the CLI's build.
    with pytest.raises(UnbuildableVersionError, match="use s2p/cartpole-swingup-mixed-s2p-v1"):
        minari.load_dataset("s2p/cartpole-swingup-mixed-s2p-v0", download=True)
    with pytest.raises(UnbuildableVersionError, match="use s2p/cartpole-swingup-mixed-states-v1"):
        build_target(tiny("cartpole-swingup-mixed-v0", states_only=True))
    with pytest.raises(UnbuildableVersionError, match="its versions are v0, v1; use .*-v1"):
        minari.load_dataset("s2p/cartpole-swingup-mixed-v5", download=True)
    # An old source that is built here can still be augmented: that is not refused.
    (minari_root / "s2p" / "cartpole-swingup-mixed-v0" / "data").mkdir(parents=True)
    refuse_unbuildable("s2p/cartpole-swingup-mixed-s2p-v0")
    with pytest.raises(UnbuildableVersionError):
        refuse_unbuildable("s2p/cartpole-swingup-mixed-states-v0")  # built, not made from it
    # Policies of one's own are not a version's: an explicit version refuses them too.
    with pytest.raises(UnbuildableVersionError, match="other than the one in"):
        build_target(tiny("cartpole-swingup-mixed-v1", policies=str(policies)))


def test_an_old_version_builds_from_its_recipe_while_its_policy_is_at_hand(policies, monkeypatch):
    own = policy_identity(policies / "cartpole-swingup")["weights_sha256"]
    rows = (
        DatasetVersion(0, own, "a policy of this test's", steps=250, seed=5, image_size=16),
        *versions.VERSIONS["cartpole-swingup-mixed"][1:],
    )
    monkeypatch.setitem(versions.VERSIONS, "cartpole-swingup-mixed", rows)
    card = build_dataset(tiny("cartpole-swingup-mixed-v0", policies=str(policies)))
    assert card["dataset_id"] == "s2p/cartpole-swingup-mixed-v0"
    # First load builds a random dataset's old version from its own recipe (seed, steps, size).
    recipe = versions.VERSIONS["cartpole-swingup-random"][0]
    rows = (
        dataclasses.replace(recipe, steps=125, seed=5, image_size=16),
        dataclasses.replace(recipe, version=1, steps=125, image_size=16),
    )
    monkeypatch.setitem(versions.VERSIONS, "cartpole-swingup-random", rows)
    old = minari.load_dataset("s2p/cartpole-swingup-random-v0", download=True)
    assert old.spec.dataset_id == "s2p/cartpole-swingup-random-v0"
    assert local_card("s2p/cartpole-swingup-random-v0")["config"]["seed"] == 5
    # A version-less id loads the newest local version: v0 while it is the only one, not a
    # build of the current v1 ...
    assert minari.load_dataset("s2p/cartpole-swingup-random").spec.dataset_id.endswith("-v0")
    # ... and v1 once it is built beside it.
    assert (
        build_dataset(BuildConfig(name="cartpole-swingup-random", steps=1, image_size=16))[
            "dataset_id"
        ]
        == "s2p/cartpole-swingup-random-v1"
    )
    newest = minari.load_dataset("s2p/cartpole-swingup-random")
    assert newest.spec.dataset_id == "s2p/cartpole-swingup-random-v1"
