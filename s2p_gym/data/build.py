"""``s2p-gym datasets build <task>-<kind>``: the paper's offline pixel datasets, built locally.

Each dataset is a Minari dataset ``s2p/<task>-<kind>-v<N>`` under ``MINARI_DATASETS_PATH``
(Minari's default ``~/.minari/datasets`` when unset), N the dataset's current version in the
table of :mod:`s2p_gym.data.versions`; after ``import s2p_gym``,
``minari.load_dataset("s2p/walker-walk-mixed")`` loads its newest local version
(:mod:`s2p_gym.data.minari_ids`).

- Pixels are stored losslessly (Minari's JPEG encoding is off); every step's
  ``infos["physics"]`` and ``infos["scene"]`` are stored too, so any frame renders again.
- Episodes are collected in parallel (``workers``) but each one is a function of its index and
  the build seed only, so the bytes do not depend on the number of workers.
- The dataset is written in a hidden staging folder and moved into place at the end: an
  interrupted or failed build leaves nothing behind, and an existing dataset is only replaced
  with ``force``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
import tempfile
import time
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
from tqdm import tqdm

from s2p_gym.config import Inline, Positional, shown_as
from s2p_gym.data.behaviour import (
    actor_policy,
    mixed_components,
    policy_folder,
    policy_identity,
    uniform_random_policy,
)
from s2p_gym.data.ids import CARD_FILE, NAMESPACE, DatasetId, split_version
from s2p_gym.data.versions import check_buildable, current_version, find_version
from s2p_gym.executors import ExecutorConfig, ordered_map
from s2p_gym.io import process_alive, write_json, writer_pid
from s2p_gym.tasks import TaskSpec, get_task, normalized_score

CODE_URL = "https://github.com/s2p-gym/s2p-gym"


def simulator_versions() -> dict[str, str]:
    """Installed versions of the packages that simulate a dataset's episodes. Another MuJoCo
    release rounds the physics differently, so the same seed then gives other episodes: each
    dataset records them."""
    from importlib.metadata import version

    return {name: version(name) for name in ("mujoco", "dm-control")}


@dataclass
class BuildConfig:
    """Arguments of ``s2p-gym datasets build``."""

    name: Annotated[Positional[str], shown_as("TASK-KIND")] = "reacher-easy-random"
    """``<task>-<kind>``: a task of the table and one of random, mixed, expert (e.g.
    walker-walk-mixed), built as its current version; ``<task>-<kind>-v<N>`` builds version N
    when the policies at hand are the ones it was built from (datasets/README.md#versions)."""
    steps: int = 50_000
    """Transitions to collect (rounded up to whole episodes), 50k as in the paper."""
    image_size: int = 64
    """Side of the stored frames."""
    seed: int = 0
    """Build seed: with the same seed, the same bytes."""
    workers: int = 1
    """Processes (or Ray actors) collecting episodes in parallel (one per core is the most
    useful)."""
    parallel: Inline[ExecutorConfig] = field(default_factory=ExecutorConfig)
    """Where the workers run: this machine's processes or a Ray cluster (same bytes)."""
    states_only: bool = False
    """Store state observations only (no pixels): id ``s2p/<task>-<kind>-states-v<N>``, the
    version of the pixel build (the same recipe)."""
    policies: str | None = None
    """Folder of ``<task>/`` policy folders; unset: the policies shipped with the package. A
    version-less name is written as the current version whatever the policies (the card records
    their hash); an explicit ``-v<N>`` must be built from that version's own policy."""
    force: bool = False
    """Replace an existing dataset of the same id."""


def build_target(config: BuildConfig) -> DatasetId:
    """The id that ``config`` builds: its name must be ``<task>-<kind>`` (the current version)
    or ``<task>-<kind>-v<N>`` (version N, which must still build from the policies at hand).

    Raises:
        ValueError: for an id of another form (or a name that is no id), saying what to pass.
        UnbuildableVersionError: version N was built from another behaviour policy (or does
            not exist); the message names the version to build instead.
    """
    target = DatasetId.parse(config.name)
    if target.with_version(None) != DatasetId(target.task, target.kind):
        raise ValueError(
            f"`s2p-gym datasets build` takes <task>-<kind>[-v<N>] (e.g. walker-walk-mixed), got "
            f"{config.name!r}: pass --states-only for a states dataset; -s2p datasets come from "
            "`s2p-gym augment`."
        )
    target = dataclasses.replace(target, states_only=config.states_only)
    if target.version is None:
        return target.with_version(current_version(target))
    check_buildable(target, config.policies)
    return target


def recipe_config(dataset_id: str, **options) -> BuildConfig:
    """The :class:`BuildConfig` of the recipe that ``dataset_id``'s version recorded (steps,
    seed, frame size; the current version for a version-less id), so that a build of a
    versioned id gives that version's bytes; ``options`` sets the rest (workers, force).

    Raises:
        UnbuildableVersionError: the table has no such version.
    """
    target = DatasetId.parse(dataset_id)
    recipe = find_version(target)
    return BuildConfig(
        name=f"{target.task}-{target.kind}-v{recipe.version}",
        states_only=target.states_only,
        steps=recipe.steps,
        seed=recipe.seed,
        image_size=recipe.image_size,
        **options,
    )


def strip_version(name: str) -> str:
    """``"cheetah-run-mixed-v0"`` -> ``"cheetah-run-mixed"`` (unchanged without a version)."""
    return split_version(name)[0]


def task_of_dataset(dataset_id: str) -> TaskSpec:
    """The task of an s2p dataset id (:class:`~s2p_gym.data.ids.DatasetId` reads it)."""
    return get_task(DatasetId.parse(dataset_id).task)


def datasets_root() -> Path:
    """``MINARI_DATASETS_PATH``, or Minari's default, as Minari itself resolves it."""
    root = os.environ.get("MINARI_DATASETS_PATH")
    # absolute: Minari joins a relative root onto paths it already made from it
    return Path(root).absolute() if root else Path.home() / ".minari" / "datasets"


# -- collection (runs in the workers) -----------------------------------------------------

_WORKER: dict = {}


def _init_worker(env_spec, folder: str | None) -> None:
    # A failing initializer makes multiprocessing respawn the worker forever: keep the error
    # and raise it from the first job instead.
    try:
        import gymnasium as gym

        _WORKER.update(env=gym.make(env_spec), folder=folder, policies={}, error=None)
    except Exception as error:  # noqa: BLE001  (re-raised in collect_episode)
        _WORKER["error"] = error


def _policy(name: str | None):
    """Loads (once per worker) the behaviour policy ``name``; ``None`` is uniform random."""
    policies = _WORKER["policies"]
    if name not in policies:
        env = _WORKER["env"]
        if name is None:
            policies[name] = uniform_random_policy(env.action_space.shape[0])
        else:
            import torch

            torch.set_num_threads(1)  # one core per worker: the pool is the parallelism
            policies[name] = actor_policy(Path(_WORKER["folder"]) / name)
    return policies[name]


def _collect_here(plan: list, initargs: tuple) -> Iterator[dict]:
    """The episodes of ``plan`` collected in this process, as one worker would: no process
    to start, so a plain script may build (or load a dataset built on first load) without a
    ``__main__`` guard. The worker's env, policies and thread count do not outlive it."""
    threads = None
    if any(policy is not None for *_, policy in plan):  # only behaviour policies need torch
        import torch

        threads = torch.get_num_threads()
    _init_worker(*initargs)
    try:
        yield from map(collect_episode, plan)
    finally:
        env = _WORKER.get("env")
        if env is not None:
            env.close()
        _WORKER.clear()
        if threads is not None:
            torch.set_num_threads(threads)


def _stack(items: list) -> object:
    """Stacks a list of (possibly nested dict) step values into arrays."""
    if isinstance(items[0], dict):
        return {key: _stack([item[key] for item in items]) for key in items[0]}
    return np.stack([np.asarray(item) for item in items])


def collect_episode(job: tuple[int, int, str | None]) -> dict:
    """One whole episode of behaviour ``job = (index, seed, policy name)`` as arrays."""
    index, seed, policy_name = job
    if _WORKER.get("error") is not None:
        raise RuntimeError(f"The collection worker failed to start: {_WORKER['error']}")
    env = _WORKER["env"]
    policy = _policy(policy_name)
    rng = np.random.default_rng(seed)
    observation, info = env.reset(seed=seed)
    policy_input = observation["state"] if isinstance(observation, dict) else observation
    observations, infos = [observation], [info]
    actions, rewards, terminations, truncations = [], [], [], []
    done = False
    while not done:
        action = np.asarray(policy(policy_input, rng), dtype=np.float32)
        observation, reward, terminated, truncated, info = env.step(action)
        policy_input = observation["state"] if isinstance(observation, dict) else observation
        observations.append(observation)
        infos.append(info)
        actions.append(action)
        rewards.append(reward)
        terminations.append(terminated)
        truncations.append(truncated)
        done = terminated or truncated
    return {
        "id": index,
        "seed": seed,
        "observations": _stack(observations),
        "actions": np.stack(actions),
        "rewards": np.asarray(rewards, dtype=np.float64),
        "terminations": np.asarray(terminations, dtype=bool),
        "truncations": np.asarray(truncations, dtype=bool),
        "infos": _stack(infos),
    }


# -- the build ------------------------------------------------------------------------------


def episode_plan(
    spec: TaskSpec, kind: str, steps: int, seed: int, folder: Path | None
) -> list[tuple[int, int, str | None]]:
    """``(index, seed, policy)`` of every episode: whole episodes covering ``steps``."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}.")
    episodes = math.ceil(steps / spec.episode_steps)
    rng = np.random.default_rng([seed, 0x5325])
    seeds = rng.integers(0, 2**31 - 1, episodes)
    if kind == "random":
        names: list[str | None] = [None] * episodes
    elif kind == "expert":
        names = ["expert"] * episodes
    else:
        assert folder is not None
        components, weights = mixed_components(folder)
        picks = rng.choice(len(components), size=episodes, p=weights)
        names = [components[i] for i in picks]
    return [(i, int(s), n) for i, (s, n) in enumerate(zip(seeds, names, strict=True))]


def _episode_buffer(episode: dict):
    from minari.data_collector import EpisodeBuffer

    return EpisodeBuffer(
        id=episode["id"],
        seed=episode["seed"],
        observations=episode["observations"],
        actions=episode["actions"],
        rewards=episode["rewards"],
        terminations=episode["terminations"],
        truncations=episode["truncations"],
        infos=episode["infos"],
    )


@contextlib.contextmanager
def minari_root(root: Path) -> Iterator[None]:
    """Points Minari at ``root`` for the duration of the block."""
    previous = os.environ.get("MINARI_DATASETS_PATH")
    # absolute: Minari joins a relative root onto paths it already made from it
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).absolute())
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def _ensure_namespace(root: Path) -> None:
    from minari.namespace import create_namespace, list_local_namespaces

    with minari_root(root):
        if NAMESPACE not in list_local_namespaces():
            create_namespace(
                NAMESPACE,
                description="S2P pixel datasets of the DeepMind Control Suite, built by s2p-gym.",
            )


def folder_size(path: Path) -> int:
    """Bytes of the files under ``path``."""
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink())


def _env_spec(spec: TaskSpec, image_size: int, obs_type: str):
    import gymnasium as gym

    registered = gym.spec(spec.env_id)
    # Every argument that changes the bytes is pinned, so recover_environment() matches the
    # data even if a default changes later.
    kwargs = {
        **registered.kwargs,
        "image_size": image_size,
        "obs_type": obs_type,
        "render_quality": "fast",
    }
    env_spec = dataclasses.replace(registered, kwargs=kwargs)
    gym.make(env_spec).close()  # bad arguments fail here, before any worker starts
    return env_spec


def build_dataset(config: BuildConfig) -> dict:
    """Builds the dataset of ``config`` and returns its card (also written as card.json)."""
    target = build_target(config)
    spec, kind, dataset_id = get_task(target.task), target.kind, str(target)
    if config.workers < 1:
        raise ValueError(f"workers must be >= 1, got {config.workers}.")
    # Checked before any worker starts; checked again when the dataset is moved into place.
    refuse_overwrite(dataset_id, config.force)
    folder = None
    if kind != "random":
        folder = policy_folder(spec.name, config.policies)
    plan = episode_plan(spec, kind, config.steps, config.seed, folder)
    obs_type = "state" if config.states_only else "pixels_state"
    env_spec = _env_spec(spec, config.image_size, obs_type)

    start = time.perf_counter()
    initargs = (env_spec, str(folder) if folder else None)
    returns: list[float] = []
    with tqdm(total=len(plan) * spec.episode_steps, desc=dataset_id, unit="step") as bar:

        def episodes():
            if config.workers == 1 and config.parallel.executor == "local":
                collected = _collect_here(plan, initargs)
            else:
                collected = ordered_map(
                    collect_episode, plan, config.workers, config.parallel, _init_worker, initargs
                )
            for episode in collected:
                returns.append(float(episode["rewards"].sum()))
                bar.update(len(episode["rewards"]))
                bar.set_postfix(ret=f"{np.mean(returns):.1f}")
                yield _episode_buffer(episode)

        def card() -> dict:
            seconds = time.perf_counter() - start
            return _card(spec, kind, config, dataset_id, plan, returns, seconds, folder)

        return write_minari_dataset(
            dataset_id,
            episodes(),
            card,
            force=config.force,
            env=env_spec,
            eval_env=env_spec,
            algorithm_name=_ALGORITHMS[kind],
            ref_min_score=spec.random_score,
            ref_max_score=spec.expert_score,
            description=_description(spec, kind, config),
        )


def refuse_overwrite(dataset_id: str, force: bool) -> Path:
    """The folder of ``dataset_id``; raises FileExistsError if it exists and not ``force``."""
    final = datasets_root() / dataset_id
    if final.exists() and not force:
        raise FileExistsError(
            f"Dataset {dataset_id} already exists at {final}; pass --force to rebuild it."
        )
    return final


def write_minari_dataset(
    dataset_id: str,
    episodes: Iterable,
    card: Callable[[], dict],
    force: bool = False,
    **metadata,
) -> dict:
    """Writes the episode buffers as the Minari dataset ``dataset_id``, atomically.

    The dataset is created in a hidden staging folder and renamed into place at the end, with
    ``card()`` (plus ``size_bytes``) written beside it as card.json; an interrupted write leaves
    nothing. ``metadata`` goes to ``minari.create_dataset_from_buffers`` (env specs, scores,
    description); pixels are stored losslessly. Returns the card.
    """
    import minari

    root = datasets_root()
    final = refuse_overwrite(dataset_id, force)
    root.mkdir(parents=True, exist_ok=True)
    remove_dead_staging(root)
    staging = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=root))
    try:
        stream = iter(episodes)
        try:
            first = next(stream)
        except StopIteration:
            raise ValueError(f"No episodes to write into {dataset_id}.") from None
        with minari_root(staging), warnings.catch_warnings():
            # The datasets are the project's, with no personal contact address to give.
            warnings.filterwarnings("ignore", message=".*author_email.*")
            dataset = minari.create_dataset_from_buffers(
                dataset_id,
                [first],
                author="s2p-gym",
                code_permalink=CODE_URL,
                requirements=[
                    "s2p-gym",
                    *(f"{name}=={v}" for name, v in simulator_versions().items()),
                ],
                data_format="hdf5",
                jpeg_encoding=False,
                **metadata,
            )
            dataset.storage.update_episodes(stream)
        staged = staging / dataset_id
        written = card()
        written["size_bytes"] = folder_size(staged)
        write_json(staged / CARD_FILE, written)
        _ensure_namespace(root)
        _move_into_place(staged, final, force)
        return written
    finally:
        shutil.rmtree(staging, ignore_errors=True)


_ALGORITHMS = {
    "random": "uniform random policy",
    "mixed": "state-based SAC, replay distribution (policy snapshots along training)",
    "expert": "state-based SAC, converged policy",
}


def _description(spec: TaskSpec, kind: str, config: BuildConfig) -> str:
    return (
        f"S2P {kind} dataset of {spec.domain}/{spec.task} ({spec.env_id}): "
        f"{config.image_size}px lossless pixels and {spec.state_dim}-d states, action repeat "
        f"{spec.action_repeat}, physics states in infos. Built by s2p-gym with seed {config.seed}."
    )


def _card(spec, kind, config, dataset_id, plan, returns, seconds, folder) -> dict:
    behaviour: dict[str, int] = {}
    for _, _, policy in plan:
        key = policy or "random"
        behaviour[key] = behaviour.get(key, 0) + 1
    return {
        "dataset_id": dataset_id,
        "task": spec.name,
        "kind": kind,
        "steps": len(plan) * spec.episode_steps,
        "episodes": len(plan),
        "image_size": None if config.states_only else config.image_size,
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "return_min": float(np.min(returns)),
        "return_max": float(np.max(returns)),
        "episode_returns": returns,
        "behaviour_episodes": behaviour,
        "policy_folder": str(folder) if folder else None,
        "policy": policy_identity(folder) if folder else None,
        "build_seconds": seconds,
        "simulator_versions": simulator_versions(),
        "config": asdict(config),
    }


def _move_into_place(staged: Path, final: Path, force: bool) -> None:
    """Renames the finished dataset onto its id; a replaced one is removed only afterwards."""
    final.parent.mkdir(parents=True, exist_ok=True)
    old = None
    if final.exists():
        if not force:  # another build finished first while this one ran
            raise FileExistsError(f"{final} appeared during the build; pass --force to replace.")
        old = final.with_name(f".{final.name}{REPLACED}{os.getpid()}")
        final.rename(old)
    staged.rename(final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


STAGING_PREFIX = ".s2p-staging-"
"""Hidden folder a dataset is written into before it is renamed into place; the writer's pid
follows, so that the folders of builds that died (SIGKILL, power loss) can be told apart."""
REPLACED = ".replaced-"
"""Name part of a dataset moved aside by ``--force``, removed once its replacement is in place;
the writer's pid follows."""


def remove_dead_staging(root: Path | None = None) -> list[Path]:
    """Deletes the staging folders under ``root`` (default: Minari's root) whose build died,
    and the replaced datasets a dead build left; returns what it deleted. Folders of builds
    still running (on this machine) are kept."""
    root = root or datasets_root()
    dead = []
    for path in [*root.glob(f"{STAGING_PREFIX}*"), *root.glob(f"{NAMESPACE}/.*{REPLACED}*")]:
        pid = writer_pid(path.name, STAGING_PREFIX) or writer_pid(path.name, REPLACED)
        if pid is None:  # not a folder a build of this release named: not ours to delete
            continue
        if not process_alive(pid):
            shutil.rmtree(path, ignore_errors=True)
            dead.append(path)
    return dead


def list_datasets(root: Path | None = None) -> list[dict]:
    """The cards of the s2p datasets built under ``root`` (default: Minari's root); removes the
    staging folders of dead builds on the way (:func:`remove_dead_staging`)."""
    root = root or datasets_root()
    if root.is_dir():
        remove_dead_staging(root)
    namespace = root / NAMESPACE
    if not namespace.is_dir():
        return []
    cards = []
    for path in sorted(namespace.iterdir()):
        card_path = path / CARD_FILE
        if not card_path.is_file():
            continue
        card = json.loads(card_path.read_text())
        card["path"] = str(path)
        cards.append(card)
    return cards


def build_identity(card: dict) -> dict:
    """What tells two builds of one dataset id apart, read from its card: the versioned id,
    the behaviour policies' weight hash (``None`` for random actions), the build seed, the
    step count, the frame size and the simulator versions."""
    return {
        "dataset_id": card["dataset_id"],
        "policy_sha256": (card.get("policy") or {}).get("weights_sha256"),
        "seed": card["config"]["seed"],
        "steps": card["steps"],
        "image_size": card["image_size"],
        "simulator_versions": card["simulator_versions"],
    }


def default_build_identity(name: str, states_only: bool = False) -> dict:
    """The :func:`build_identity` that ``s2p-gym datasets build <name>`` would give today with
    its defaults and the shipped policies, computed without building anything."""
    config = BuildConfig(name=strip_version(name), states_only=states_only)
    target = build_target(config)
    spec = get_task(target.task)
    policy = None
    if target.kind != "random":
        policy = policy_identity(policy_folder(target.task))["weights_sha256"]
    return {
        "dataset_id": str(target),
        "policy_sha256": policy,
        "seed": config.seed,
        "steps": math.ceil(config.steps / spec.episode_steps) * spec.episode_steps,
        "image_size": None if states_only else config.image_size,
        "simulator_versions": simulator_versions(),
    }


def local_card(dataset_id: str, root: Path | None = None) -> dict | None:
    """The card of the local build of ``dataset_id`` (versioned; ``None`` if not built)."""
    path = (root or datasets_root()) / dataset_id / CARD_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def dataset_cards_markdown(cards: list[dict]) -> str:
    """The dataset table of the README: returns, normalised scores, size, build time."""
    lines = [
        "| dataset | episodes | steps | return mean +- std | min / max | normalised score "
        "| size | build |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for card in cards:
        spec = get_task(card["task"])
        score = "-"
        if spec.has_reference_scores:
            score = f"{normalized_score(spec, card['return_mean']):.1f}"
        lines.append(
            f"| `{card['dataset_id']}` | {card['episodes']} | {card['steps']} | "
            f"{card['return_mean']:.1f} +- {card['return_std']:.1f} | "
            f"{card['return_min']:.1f} / {card['return_max']:.1f} | {score} | "
            f"{card['size_bytes'] / 2**20:.0f} MiB | {card['build_seconds'] / 60:.1f} min |"
        )
    return "\n".join(lines)
