"""``s2p-gym augment``: S2P data augmentation, the paper's Algorithm 1.

Given a real dataset D, its dynamics ensemble and its generator G, repeat until enough
transitions: draw a start ``(I_t, s_t)`` from D, roll ``horizon`` steps with the rollout
policy eta and the ensemble (one random member per step, penalised reward ``r - lambda u``),
render each next state with G from the previous frame (recurrently), and store the result.

The output is a Minari dataset ``s2p/<task>-<kind>-s2p-v<N>``, N the version of the real
dataset it was imagined from (:mod:`s2p_gym.data.versions`; its card names that source's
versioned id and the models). Each of its episodes is one
imagined rollout, preceded by up to ``context_frames - 1`` real frames of the source episode
(the real transitions between them included), so that frame-stacking learners see the same
history as on real data. ``infos["synthetic"]`` marks the imagined observations;
:func:`s2p_gym.data.loader.load_offline_data` turns it into ``OfflineData.synthetic``, which
:class:`s2p_gym.data.mixing.MixedSampler` draws from.

``--states-only`` keeps the imagined transitions and draws no frame: the ensemble alone, from
the states of a pixel or states-only dataset, into ``s2p/<task>-<kind>-states-s2p-v<N>``, whose
observations are state vectors as in ``s2p-gym datasets build --states-only`` (same episode
layout and infos). It asks whether model-based augmentation helps a state-based learner
before any picture is drawn: the states rung of the Table 1 ladder.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from s2p_gym.config import ComputeConfig, Inline
from s2p_gym.data.behaviour import actor_policy
from s2p_gym.data.build import (
    datasets_root,
    refuse_overwrite,
    task_of_dataset,
    write_minari_dataset,
)
from s2p_gym.data.ids import DatasetId
from s2p_gym.data.loader import load_offline_data
from s2p_gym.data.minari_ids import resolve_dataset_id
from s2p_gym.data.versions import derived_version
from s2p_gym.envs.synthetic_env import Imagination
from s2p_gym.executors import ExecutorConfig, ordered_map
from s2p_gym.io import weights_sha256
from s2p_gym.tasks import get_task
from s2p_gym.zoo import folder_or_entry

__all__ = ["AugmentConfig", "augment", "rollout_policy", "augmented_dataset_name"]

# (states (B, ns), rng) -> actions (B, na) in [-1, 1].
BatchPolicy = Callable[[np.ndarray, np.random.Generator], np.ndarray]


@dataclass
class AugmentConfig:
    """Arguments of ``s2p-gym augment``."""

    dataset: str = "s2p/reacher-easy-random"
    """Real dataset D: start frames (start states with ``--states-only``, which also takes a
    states-only ``s2p/<task>-<kind>-states``) and the env spec of the output."""
    generator: str | None = None
    """Folder of the trained generator (``s2p-gym train generator --out``); unset: the zoo's
    generator of the dataset's task (``s2p-gym zoo list``). Not with ``--states-only``."""
    dynamics: str | None = None
    """Folder of the trained dynamics ensemble (``s2p-gym train dynamics --out``); unset: the
    zoo's ensemble of the dataset's task."""
    policy: str = "random"
    """Rollout policy eta: ``random`` (uniform; the paper's choice for mixed/expert data), the
    run folder of ``s2p-gym train eta`` (a state-based offline RL policy trained on the
    dataset: the paper's choice for random data, Table 2), or the path stem of a SAC policy,
    e.g. ``<policies>/reacher-easy/expert`` (stochastic)."""
    horizon: int = 1
    """Imagined steps per rollout, M (paper: 1; 5 tested). Frames are generated recurrently."""
    transitions: int | None = None
    """Imagined transitions to generate; unset: as many as the real dataset holds."""
    uncertainty: Literal["max_var", "ens_var", "average"] = "max_var"
    """Uncertainty u of the penalty (paper, section 3.2): the largest member variance, the
    variance of the members' means, or their average."""
    penalty: float | None = None
    """lambda of ``r - lambda * u``; unset: the task's value (paper, appendix: 2; finger-spin 1)."""
    reward: Literal["model", "next-state"] = "model"
    """Where the raw imagined reward comes from: ``model``, the dynamics ensemble's reward
    head (Algorithm 1); ``next-state``, the task's reward computed from the predicted next
    state, for tasks whose state decides it (reacher-easy, ball-in-cup-catch;
    :mod:`s2p_gym.envs.next_state_rewards`). The penalty applies either way. Not in the
    paper."""
    oracle: bool = False
    """Render the imagined states with MuJoCo instead of the generator (reacher-easy,
    cartpole-swingup, ball-in-cup-catch, whose observed state determines the physics): the
    same imagined transitions with true frames, which separates what the generator's image
    errors cost from what the dynamics model's cost. Not in the paper."""
    oracle_dynamics: bool = False
    """Step the imagined transitions with MuJoCo instead of the dynamics ensemble (the tasks
    of ``--oracle``): the same start states and rollout policy with true next states and
    rewards (``--reward model`` is then MuJoCo's; no uncertainty, so no penalty), which
    separates what the ensemble's errors cost from what the rollout policy's transitions
    cost. Takes no ``--dynamics``. Not in the paper."""
    states_only: bool = False
    """Store the imagined transitions without frames: no generator is loaded and nothing is
    drawn, only the dynamics ensemble runs. The output (default
    ``s2p/<task>-<kind>-states-s2p``) holds state observations only, like ``s2p-gym datasets
    build --states-only``, for the states rung of the Table 1 ladder: does model-based
    augmentation help a state-based learner before any picture is drawn? The start states
    come from the dataset's states, so a states-only dataset is a valid source. Not in the
    paper."""
    context_frames: int = 3
    """Real frames stored in front of each rollout (up to and including I_t): the frame stack
    learners will use (real states with ``--states-only``, for the same episode layout)."""
    batch_size: int = 256
    """Rollouts generated in parallel."""
    compile: bool = False
    """``torch.compile`` the generator: a one-off compile time for faster steps after it."""
    name: str | None = None
    """Output dataset id without version; unset: ``s2p/<task>-<kind>-s2p``
    (``s2p/<task>-<kind>-states-s2p`` with ``--states-only``)."""
    seed: int = 0
    """Seed of the start frames, the members, the policy and the dataset's bytes."""
    workers: int = 1
    """Processes (or Ray actors) generating batches of rollouts at once, each with the models
    and the dataset loaded once. Split work draws every batch from a random stream of its own,
    seeded by (``seed``, batch), so the bytes depend on the seed and ``batch_size`` but not on
    the number of workers or on the executor; they differ from one process's single stream
    (``workers`` 1, local)."""
    parallel: Inline[ExecutorConfig] = field(default_factory=ExecutorConfig)
    """Where the workers run: this machine's processes or a Ray cluster (same bytes); on
    CUDA each worker takes a share of the GPUs."""
    compute: Inline[ComputeConfig] = field(default_factory=ComputeConfig)
    """Device, CPU threads (unset: torch's default, 1 per worker when ``workers`` > 1) and
    the generator's precision (``bf16`` autocast pays on bfloat16 hardware)."""
    force: bool = False
    """Replace an existing output dataset."""

    @property
    def split(self) -> bool:
        """Whether the batches run as independent jobs (see ``workers``)."""
        return self.workers > 1 or self.parallel.executor != "local"


def augmented_dataset_name(dataset_id: str, states_only: bool = False) -> str:
    """``s2p/cheetah-run-mixed(-v0)`` -> ``s2p/cheetah-run-mixed-s2p``; with ``states_only``,
    ``s2p/cheetah-run-mixed(-states)(-v0)`` -> ``s2p/cheetah-run-mixed-states-s2p``."""
    source = DatasetId.parse(dataset_id)
    real = f"s2p/{source.task}-{source.kind}"
    if source.augmented:
        raise ValueError(
            f"{dataset_id} is an augmented dataset; augment a real one such as {real} (or "
            f"{real}-states with --states-only), or name the output with --name."
        )
    if source.states_only and not states_only:
        raise ValueError(
            f"{dataset_id} stores states only, which the generator cannot start from: pass "
            f"--states-only (-> {real}-states-s2p), or augment the pixel dataset {real}, or "
            "name the output with --name."
        )
    return str(replace(source, states_only=states_only, augmented=True, version=None))


def rollout_policy(policy: str, action_dim: int) -> BatchPolicy:
    """The batched rollout policy named by ``policy``: ``random``, the run folder of a
    state-based offline policy (``s2p-gym train eta``; deterministic) or a SAC path stem."""
    if policy == "random":
        return lambda states, rng: rng.uniform(-1.0, 1.0, (len(states), action_dim)).astype(
            np.float32
        )
    stem = Path(policy)
    if (stem / "policy.json").is_file():
        from s2p_gym.offline.algorithms import load_algorithm

        learner = load_algorithm(stem)
        if not learner.on_latents:
            raise ValueError(f"{stem} holds a pixel policy; eta acts on states.")
        return lambda states, rng: learner.act(np.asarray(states, np.float32))
    if not stem.with_suffix(".safetensors").is_file():
        raise FileNotFoundError(
            f"No policy at {stem}.safetensors nor a run folder with policy.json; pass "
            "'random', a `s2p-gym train eta` run folder or a path stem like "
            "<policies>/reacher-easy/expert."
        )

    return actor_policy(stem)


def _context(data, frame: int, length: int) -> np.ndarray:
    """The real frames ``max(episode start, frame - length + 1) .. frame``."""
    first = max(int(data.episode_start[frame]), frame - length + 1)
    return np.arange(first, frame + 1)


def _imagined_values(steps, key: str, row: int, offset: int, fill, dtype) -> np.ndarray:
    """One entry per observation: ``fill`` for the real context, then the rollout's values."""
    values = np.full(offset + len(steps), fill, dtype)
    values[offset:] = [result[key][row] for _, result in steps]
    return values


def _transition_of_frame(data) -> np.ndarray:
    """For every stored frame, the transition that leaves it (-1 for an episode's last)."""
    transition_of_frame = np.full(len(data.states), -1, np.int64)
    transition_of_frame[data.obs_index] = np.arange(len(data))
    return transition_of_frame


def _rollout_batch(prepared: dict, config: AugmentConfig, size: int, rng) -> list:
    """``size`` imagined rollouts at once, as Minari episode buffers numbered from 0, with
    the models and data of :func:`_prepare`."""
    from minari.data_collector import EpisodeBuffer

    imagination, data, policy = prepared["imagination"], prepared["data"], prepared["policy"]
    transition_of_frame = prepared["transition_of_frame"]
    frames, states, initial, previous, _ = imagination.start(rng, size)
    root_x = imagination.start_root_x(frames)
    steps = []
    for _ in range(config.horizon):
        actions = np.clip(np.asarray(policy(states, rng), np.float32), -1.0, 1.0)
        result = imagination.step(states, initial, previous, actions, rng, root_x)
        steps.append((actions, result))
        states, previous, root_x = result["state"], result["frame"], result["root_x"]
    episodes = []
    for row in range(size):
        context = _context(data, int(frames[row]), config.context_frames)
        real_steps = transition_of_frame[context[:-1]]
        observations = np.concatenate(
            [data.states[context], np.stack([r["state"][row] for _, r in steps])]
        )
        if not imagination.states_only:
            pixels = np.concatenate(
                [data.frames[context], np.stack([r["pixels"][row] for _, r in steps])]
            )
            observations = {"pixels": pixels, "state": observations}
        actions = np.concatenate([data.actions[real_steps], np.stack([a[row] for a, _ in steps])])
        rewards = np.concatenate(
            [data.rewards[real_steps], [r["reward"][row] for _, r in steps]]
        ).astype(np.float64)
        length = len(rewards)
        synthetic = np.zeros(length + 1, bool)
        synthetic[len(context) :] = True

        truncations = np.zeros(length, bool)
        truncations[-1] = True
        episodes.append(
            EpisodeBuffer(
                id=row,
                observations=observations,
                actions=actions,
                rewards=rewards,
                terminations=np.zeros(length, bool),
                truncations=truncations,
                infos={
                    "synthetic": synthetic,
                    "raw_reward": _imagined_values(
                        steps, "raw_reward", row, len(context), 0.0, np.float32
                    ),
                    "uncertainty": _imagined_values(
                        steps, "uncertainty", row, len(context), 0.0, np.float32
                    ),
                    "member": _imagined_values(steps, "member", row, len(context), -1, np.int64),
                    "source_frame": np.full(length + 1, int(frames[row]), np.int64),
                },
            )
        )
    return episodes


def _state_env_spec(env_spec):
    """The source's env spec observing states only, as ``datasets build --states-only`` pins
    it: Minari takes the output's observation space from it, and ``recover_environment()``
    then gives an env whose observations are the stored state vectors."""
    if env_spec is None:
        return None
    return replace(env_spec, kwargs={**env_spec.kwargs, "obs_type": "state"})


def _batch_sizes(count: int, batch_size: int) -> list[int]:
    return [min(batch_size, count - start) for start in range(0, count, batch_size)]


def _batch_rng(seed: int, batch: int | None) -> np.random.Generator:
    """The stream of one job (``batch``), or the single stream of unsplit work (``None``)."""
    return np.random.default_rng([seed, 0x52A9] if batch is None else [seed, 0x52A9, batch])


# -- split work: each worker loads the models and the dataset once --------------------------

_WORKER: dict = {}


def _init_worker(config: AugmentConfig) -> None:
    # A failing initializer makes multiprocessing respawn the worker forever: keep the error
    # and raise it from the first job instead.
    try:
        import torch

        torch.set_num_threads(config.compute.threads or 1)
        _WORKER.update(config=config, error=None, **_prepare(config, progress=False))
    except Exception as error:  # noqa: BLE001  (re-raised in _generate_batch)
        _WORKER["error"] = error


def _generate_batch(job: tuple[int, int]) -> list:
    batch, size = job
    worker = _WORKER
    if worker["error"] is not None:
        raise RuntimeError("an augmentation worker failed to start") from worker["error"]
    config = worker["config"]
    return _rollout_batch(worker, config, size, _batch_rng(config.seed, batch))


def _rollouts(config: AugmentConfig, prepared: dict, count: int, bar) -> Iterator:
    """Yields the ``count`` imagined rollouts as numbered episode buffers, in batch order."""
    sizes = _batch_sizes(count, config.batch_size)
    if config.split:
        batches = ordered_map(
            _generate_batch, list(enumerate(sizes)), config.workers, config.parallel,
            _init_worker, (config,), device=config.compute.device,
        )  # fmt: skip
    else:
        rng = _batch_rng(config.seed, None)
        batches = (_rollout_batch(prepared, config, size, rng) for size in sizes)
    episode_id = 0
    for episodes in batches:
        for episode in episodes:
            yield replace(episode, id=episode_id)
            episode_id += 1
        bar.update(len(episodes) * config.horizon)


REWARD_SOURCES = ("model", "next-state")


def _check(config: AugmentConfig) -> None:
    for name in ("horizon", "context_frames", "batch_size", "workers"):
        if getattr(config, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(config, name)}.")
    if config.states_only and (config.oracle or config.generator):
        given = "--oracle" if config.oracle else f"--generator {config.generator}"
        raise ValueError(
            f"--states-only draws no frames, so it takes no {given}: drop it to imagine "
            "states alone (only --dynamics is used), or drop --states-only to draw frames."
        )
    if config.oracle_dynamics and config.dynamics:
        raise ValueError(
            f"--oracle-dynamics steps MuJoCo in the ensemble's place, so it takes no "
            f"--dynamics {config.dynamics}: drop one of the two."
        )
    if config.transitions is not None and config.transitions < 1:
        raise ValueError(f"transitions must be >= 1 (or unset), got {config.transitions}.")
    if config.reward not in REWARD_SOURCES:
        raise ValueError(f"reward must be one of {REWARD_SOURCES}, got {config.reward!r}.")


def resolve_models(config: AugmentConfig, task: str) -> tuple[str | None, str | None]:
    """The generator and dynamics folders: the config's, or the zoo's entry of ``task``
    (no generator for the oracle nor for states only, no dynamics for the oracle's)."""
    dynamics = (
        None if config.oracle_dynamics else folder_or_entry(config.dynamics, task, "--dynamics")
    )
    if config.oracle or config.states_only:  # MuJoCo draws the frames, or none is drawn
        return None, dynamics
    return folder_or_entry(config.generator, task, "--generator"), dynamics


class _RolloutStats:
    """Rewards and uncertainties of the imagined transitions written so far, for the card."""

    def __init__(self) -> None:
        self.values: dict[str, list[np.ndarray]] = {
            "reward": [],
            "raw_reward": [],
            "uncertainty": [],
        }

    def add(self, episode) -> None:
        imagined = episode.infos["synthetic"][1:]
        self.values["reward"].append(episode.rewards[imagined])
        self.values["raw_reward"].append(episode.infos["raw_reward"][1:][imagined])
        self.values["uncertainty"].append(episode.infos["uncertainty"][1:][imagined])

    def card(
        self,
        config: AugmentConfig,
        output: str,
        task: str,
        imagination,
        rollouts: int,
        seconds: float,
    ) -> dict:
        summary = {key: np.concatenate(values) for key, values in self.values.items()}
        reward = summary["reward"]
        return {
            "dataset_id": output,
            "task": task,
            "kind": "s2p",
            "source_dataset": config.dataset,  # versioned: augment() resolves it
            "synthetic_transitions": rollouts * config.horizon,
            "rollouts": rollouts,
            "steps": int(sum(len(v) for v in self.values["reward"])),
            "episodes": rollouts,
            "image_size": imagination.image_size,
            "reward_mean": float(reward.mean()),
            "raw_reward_mean": float(summary["raw_reward"].mean()),
            "uncertainty_mean": float(summary["uncertainty"].mean()),
            "uncertainty_max": float(summary["uncertainty"].max()),
            "penalty": imagination.penalty,
            "transitions_per_s": rollouts * config.horizon / seconds,
            "build_seconds": seconds,
            # dataset tables expect these; per-rollout returns mean little for M = 1
            "return_mean": float(reward.mean() * config.horizon),
            "return_std": float(reward.std() * config.horizon),
            "return_min": float(reward.min()),
            "return_max": float(reward.max()),
            "config": asdict(config),
        }


def _task_spec(config: AugmentConfig, task: str | None):
    """The task whose models and rewards the augmentation runs: ``task`` if given (the
    zero-shot commands), else the dataset's."""
    return get_task(task) if task else task_of_dataset(config.dataset)


def _prepare(
    config: AugmentConfig,
    data=None,
    policy: BatchPolicy | None = None,
    start_frames: np.ndarray | None = None,
    reward_fn=None,
    task: str | None = None,
    progress: bool = True,
) -> dict:
    """The source dataset, its data, the imagination and the rollout policy of ``config``
    (what the main process and every worker build once)."""
    import minari

    spec = _task_spec(config, task)
    generator, dynamics = resolve_models(config, spec.model_task)  # cheetah-jump: cheetah-run's
    from s2p_gym.devices import resolve_compute  # torch: off the cheap `import s2p_gym` path
    from s2p_gym.envs.state_physics import OracleDynamics, OracleRenderer  # torch, likewise
    from s2p_gym.models.generator import saved_config  # torch, likewise

    compute = resolve_compute(config.compute)
    source = minari.load_dataset(config.dataset)
    if data is None:
        # a generator with floor maps tracks its camera from the start frames' physics states
        with_physics = generator is not None and saved_config(generator).floor_maps
        data = load_offline_data(
            source,
            progress=progress,
            with_physics=with_physics,
            with_frames=not config.states_only,  # the start states are all it reads
        )
    if config.states_only:  # frames handed in are held for nothing
        data = replace(data, frames_chw=None)
    elif data.frames_chw is None:
        raise ValueError(
            f"{config.dataset} stores states only, with no frame to start the generator from: "
            "pass --states-only to imagine states alone, or augment its pixel dataset."
        )
    if reward_fn is None and config.reward == "next-state":
        reward_fn = spec.next_state_reward_function()
    renderer, stepper = generator, dynamics
    if config.oracle:
        renderer = OracleRenderer(spec.name, data.frames_chw.shape[-1])
    if config.oracle_dynamics:
        stepper = OracleDynamics(spec.name)
    imagination = Imagination(
        stepper,
        renderer,
        data,
        task=spec.name,
        penalty=config.penalty,
        uncertainty=config.uncertainty,
        start_frames=start_frames,
        reward_fn=reward_fn,
        precision=compute.precision,
        compile=config.compile,
        device=compute.device,
        states_only=config.states_only,
    )
    return {
        "compute": compute,
        "spec": spec,
        "source": source,
        "data": data,
        "generator": generator,
        "dynamics": dynamics,
        "imagination": imagination,
        "policy": policy or rollout_policy(config.policy, imagination.action_dim),
        "transition_of_frame": _transition_of_frame(data),
    }


def _output_name(config: AugmentConfig) -> str:
    """The output id without version: ``--name``, which a dataset other than the S2P one
    (an oracle's, rewards from the next state) must give, else the S2P dataset's."""
    default = augmented_dataset_name(config.dataset, config.states_only)
    if config.name:
        return config.name
    oracles = [
        flag
        for flag, used in (("oracle", config.oracle), ("oracle-dynamics", config.oracle_dynamics))
        if used
    ]
    if oracles:
        raise ValueError(
            "An oracle dataset is not the S2P one: name it, e.g. --name "
            f"{default.removesuffix('-s2p')}-{'-'.join(oracles)}."
        )
    if config.reward != "model":
        raise ValueError(
            "Rewards computed from the next state are not the S2P dataset's: name it, e.g. "
            f"--name {default}-next-state-reward."
        )
    return default


def augment(
    config: AugmentConfig,
    data=None,
    policy: BatchPolicy | None = None,
    start_frames: np.ndarray | None = None,
    reward_fn=None,
    task: str | None = None,
) -> dict:
    """Runs Algorithm 1 and writes the augmented dataset; returns its card.

    ``data`` (an OfflineData of ``config.dataset``), ``policy``, ``start_frames`` and
    ``reward_fn`` (see :class:`~s2p_gym.envs.synthetic_env.Imagination`) override what the
    config names; the zero-shot commands use them, in one process.
    """
    _check(config)
    overrides = (data, policy, start_frames, reward_fn)
    if config.split and any(value is not None for value in overrides):
        raise ValueError(
            "Overridden data, policies, start frames or rewards (the zero-shot commands) run "
            "in one process: workers 1, executor local."
        )
    name = _output_name(config)
    if config.reward == "next-state":  # a task without one fails here, before any loading
        _task_spec(config, task).next_state_reward_function()
    # The newest local version of a version-less source, once: the output takes its version,
    # and the workers and the card read that same one.
    config = replace(config, dataset=resolve_dataset_id(config.dataset, datasets_root()))
    output = f"{name}-v{derived_version(config.dataset)}"
    refuse_overwrite(output, config.force)  # before minutes of generation, not after
    prepared = _prepare(config, data, policy, start_frames, reward_fn, task)
    spec, source, imagination = prepared["spec"], prepared["source"], prepared["imagination"]
    generator, dynamics = prepared["generator"], prepared["dynamics"]
    rollouts = math.ceil((config.transitions or len(prepared["data"])) / config.horizon)
    # The models by their weights, not their paths: a model retrained under the same folder
    # makes other bytes, and an experiment's record tells the two datasets apart by this.
    models = {
        "generator_sha256": weights_sha256(generator) if generator else None,
        "dynamics_sha256": weights_sha256(dynamics) if dynamics else None,
        "policy_sha256": (
            None
            if policy is not None or config.policy == "random"
            else weights_sha256(config.policy)
        ),
    }
    stats, start = _RolloutStats(), time.perf_counter()

    def episodes() -> Iterator:
        with tqdm(total=rollouts * config.horizon, desc=output, unit="transition") as bar:
            for episode in _rollouts(config, prepared, rollouts, bar):
                stats.add(episode)
                yield episode

    def card() -> dict:
        seconds = time.perf_counter() - start
        card = stats.card(config, output, spec.name, imagination, rollouts, seconds)
        return card | {"compute": prepared["compute"].describe(), "models": models}

    env_spec = _state_env_spec(source.env_spec) if config.states_only else source.env_spec
    stepped_by = (
        "MuJoCo's dynamics (the oracle's)"
        if config.oracle_dynamics
        else (f"a dynamics ensemble ({dynamics})")
    )
    if config.oracle:
        drawn_by = "and MuJoCo's rendering (the oracle)"
    elif config.states_only:
        drawn_by = "alone: state observations, no frames"
    else:
        drawn_by = f"and the S2P generator ({generator})"
    return write_minari_dataset(
        output,
        episodes(),
        card,
        force=config.force,
        env=env_spec,
        eval_env=env_spec,
        algorithm_name=(
            f"S2P augmentation (Algorithm 1): {config.policy} rollouts of horizon "
            f"{config.horizon}, penalty {imagination.penalty} x {config.uncertainty}"
        ),
        ref_min_score=spec.random_score,
        ref_max_score=spec.expert_score,
        description=(
            f"S2P-synthetic transitions imagined from {config.dataset}: {stepped_by} "
            f"{drawn_by}. Each episode is one rollout after up to "
            f"{config.context_frames - 1} real context transitions; infos['synthetic'] marks "
            "the imagined observations, infos['raw_reward'] the unpenalised rewards."
        ),
    )
