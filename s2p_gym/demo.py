"""The main job, ``s2p-gym demo``: the whole S2P pipeline, small enough for two CPU cores.

1. build a small random-policy pixel dataset of a real S2P env (default: reacher-easy);
2. take the task's pretrained generator and dynamics ensemble from the zoo (or, with
   ``--models train`` or a task the zoo lacks, train both on the dataset, briefly);
3. score the generator on held-out episodes next to the "copy the previous frame" baseline;
4. augment the dataset with imagined transitions (Algorithm 1);
5. roll the synthetic env next to the real one from the same start with the same actions,
   and time both, in each arithmetic the hardware runs fast; the fastest is reported.

Everything lands in ``--out DIR``: ``report.json`` (``psnr``, ``ssim``, ``copy_prev_psnr``,
``synthetic_steps_per_s``, ``real_steps_per_s``, the dynamics error, where the models came
from, the run time of each stage), ``real_vs_imagined.gif``/``.png`` (real | imagined | abs
error), the models it trained, and the datasets (a Minari root, ``DIR/datasets``).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from s2p_gym import zoo
from s2p_gym.augment import AugmentConfig, augment
from s2p_gym.config import ComputeConfig, Inline
from s2p_gym.data.build import BuildConfig, build_dataset, minari_root
from s2p_gym.data.loader import load_offline_data
from s2p_gym.devices import bf16_is_fast, resolve_compute
from s2p_gym.envs.synthetic_env import Imagination, SyntheticEnv, SyntheticVectorEnv
from s2p_gym.evaluation.generator_quality import EvaluateGeneratorConfig, evaluate_generator
from s2p_gym.io import save_gif, save_strip, write_json
from s2p_gym.models.generator import saved_config
from s2p_gym.tasks import get_task
from s2p_gym.training.dynamics import (
    DynamicsEvaluateConfig,
    DynamicsTrainConfig,
    evaluate_checkpoint,
)
from s2p_gym.training.dynamics import train as train_dynamics
from s2p_gym.training.generator import GeneratorTrainConfig
from s2p_gym.training.generator import train as train_generator
from s2p_gym.training.run import RunConfig

__all__ = ["DemoConfig", "run_demo"]

REPORT_FILE = "report.json"
HELD_OUT_SEED_OFFSET = 1_000
"""The zoo's models trained on the seed-0 build of their dataset; with them, the demo draws its
episodes from seed ``seed + HELD_OUT_SEED_OFFSET``, which those models never saw."""


@dataclass
class DemoConfig:
    """Arguments of ``s2p-gym demo``."""

    out: str = "runs/demo"
    """Folder everything is written to."""
    task: str = "reacher-easy"
    """Task of the table."""
    episodes: int = 8
    """Episodes of the small random dataset (reacher-easy: 250 steps each)."""
    image_size: int = 64
    """Side of the frames."""
    generator_steps: int = 250
    """Gradient steps of the generator (the README's generators train 1000s)."""
    generator_batch_size: int = 2
    """Chains per generator step (each of the trainer's default 6 recurrent frames)."""
    keypoint_steps: int = 4000
    """Adam steps of the body maps' keypoint fit before the generator trains (the trainer's
    default; a generator trained for a handful of steps needs far fewer)."""
    models: Literal["zoo", "train"] = "zoo"
    """``zoo``: the task's pretrained generator and dynamics ensemble (``s2p-gym zoo list``);
    ``train``: train both here, briefly. A task the zoo lacks is trained."""
    generator: str | None = None
    """Folder of an already trained generator for this task and size: skips its training.
    The demo's episodes are those of the seed-0 dataset: with a generator trained on that
    dataset, pass ``--seed 1`` so that it is scored on episodes it has not seen."""
    dynamics_steps: int = 1500
    """Gradient steps of the dynamics ensemble at most (it may stop early)."""
    augment_transitions: int = 2000
    """Imagined transitions written to the augmented dataset."""
    rollout_steps: int = 40
    """Steps of the real-vs-imagined rollout (the GIF)."""
    evaluation_episodes: int = 2
    """Held-out episodes the generator is scored on, every frame of each generated in turn."""
    vector_envs: int = 64
    """Imagined envs stepped at once for the synthetic throughput."""
    throughput_steps: int = 100
    """Real env steps timed for the real throughput."""
    compute: Inline[ComputeConfig] = field(default_factory=lambda: ComputeConfig(threads=1))
    """Device, CPU threads and precision of every stage. One thread is the safe default:
    small batches gain little from more threads, and lose much when other jobs share the
    cores."""
    seed: int = 0
    """Seed of every stage."""
    force: bool = False
    """Run again into an ``out`` that holds a finished demo (its files are replaced); the
    models of a demo that did not finish are replaced without asking."""


@contextlib.contextmanager
def _timed(stages: dict, name: str):
    """Records the seconds the block takes as ``stages[name]``."""
    print(f"[demo] {name} ...", flush=True)
    start = time.perf_counter()
    yield
    stages[name] = round(time.perf_counter() - start, 2)


def _real_throughput(env_id: str, image_size: int, steps: int, seed: int) -> tuple[float, int]:
    """Real pixel steps per second (random actions) and the env's frame rate."""
    env = gym.make(env_id, image_size=image_size)
    fps = env.unwrapped.metadata["render_fps"]
    env.reset(seed=seed)
    env.action_space.seed(seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed, fps


def _synthetic_throughput(imagination, num_envs: int, steps: int, seed: int) -> dict:

    rates = {}
    single = SyntheticEnv(imagination=imagination)
    single.reset(seed=seed)
    single.action_space.seed(seed)
    start = time.perf_counter()
    for _ in range(steps):
        if single.step(single.action_space.sample())[3]:
            single.reset()
    rates["single"] = steps / (time.perf_counter() - start)
    vector = SyntheticVectorEnv(num_envs, imagination=imagination)
    vector.reset(seed=seed)
    vector.action_space.seed(seed)
    iterations = max(2, steps // num_envs)
    start = time.perf_counter()
    for _ in range(iterations):
        vector.step(vector.action_space.sample())
    rates[f"vector_{num_envs}"] = iterations * num_envs / (time.perf_counter() - start)
    return rates


def _real_vs_imagined(imagination, data, episode_start: int, steps: int, seed: int):
    """Rolls the imagined env from a real frame with the episode's own actions (open loop)."""
    length = int(np.sum(data.episode_start == episode_start)) - 1
    steps = min(steps, length)
    rng = np.random.default_rng(seed)
    frames, states, initial, previous, _ = imagination.start(
        rng, 1, np.array([episode_start], np.int64)
    )
    imagined = []
    root_x = imagination.start_root_x(frames)
    first_transition = int(np.searchsorted(data.obs_index, episode_start))
    for t in range(steps):
        action = data.actions[first_transition + t][None]
        result = imagination.step(states, initial, previous, action, rng, root_x)
        states, previous, root_x = result["state"], result["frame"], result["root_x"]
        imagined.append(result["pixels"][0])
    real = data.frames[episode_start + 1 : episode_start + 1 + steps]
    imagined = np.stack(imagined)
    error = np.abs(real.astype(np.int16) - imagined.astype(np.int16)).astype(np.uint8)
    return np.concatenate([real, imagined, error], axis=2)


def _held_out_episode(generator_dir: Path, data) -> int:
    """First frame of an episode the generator was not trained on (its split), else the last
    episode of the data."""
    starts = np.unique(data.episode_start)
    split = generator_dir / "split.json"
    if split.is_file():
        for start in json.loads(split.read_text())["holdout_episode_starts"]:
            if start in starts:
                return int(start)
    return int(starts[-1])


def _prepare(config: DemoConfig) -> Path:
    """Checks the config and readies ``out``: a finished demo is kept unless ``force``; the
    models of an unfinished one are its own, half-trained, and are removed."""
    if config.episodes < 2:
        raise ValueError(f"episodes must be >= 2 (one is held out), got {config.episodes}.")
    for name in (
        "generator_steps",
        "keypoint_steps",
        "dynamics_steps",
        "augment_transitions",
        "rollout_steps",
        "evaluation_episodes",
    ):
        if getattr(config, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(config, name)}.")
    out = Path(config.out)
    if (out / REPORT_FILE).exists() and not config.force:
        raise FileExistsError(f"{out} holds a previous demo; pass --force or another --out.")
    own_models = [out / "dynamics"] + ([] if config.generator else [out / "generator"])
    for folder in own_models:
        shutil.rmtree(folder, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    return out


@dataclass
class _Models:
    """Where the demo's two models come from, and what is known of them."""

    generator: Path
    dynamics: Path
    sources: dict[str, str]
    dynamics_error: dict
    generator_images_per_s: float | None = None


def _zoo_entry(config: DemoConfig):
    """The zoo's entry of the task when the demo should and can use it, else None."""
    entry = zoo.entries().get(config.task) if config.models == "zoo" else None
    return entry if entry is not None and entry.image_size == config.image_size else None


def _models(config: DemoConfig, entry, dataset_id: str, out: Path, stages: dict) -> _Models:
    """The zoo's models of the task (``entry``, None: none to use), a given generator, or
    models trained here."""
    if entry is not None:
        with _timed(stages, "dynamics evaluation"):
            error = _dynamics_error(entry.folder, dataset_id, out)
        dynamics, sources = entry.folder, {"dynamics": "zoo"}
    else:
        with _timed(stages, "dynamics"):
            error = _train_dynamics(config, dataset_id, out)["evaluation"]
        dynamics, sources = out / "dynamics", {"dynamics": "trained here"}
    if config.generator:
        return _Models(Path(config.generator), dynamics, sources | {"generator": "given"}, error)
    if entry is not None:
        return _Models(entry.folder, dynamics, sources | {"generator": "zoo"}, error)
    with _timed(stages, "generator"):
        summary = _train_generator(config, dataset_id, out)
    sources["generator"] = "trained here"
    return _Models(out / "generator", dynamics, sources, error, summary["images_per_s"])


def _dynamics_error(folder: Path, dataset_id: str, out: Path) -> dict:
    """Held-out state error per horizon of a trained ensemble on the demo's episodes."""
    report = evaluate_checkpoint(
        DynamicsEvaluateConfig(
            checkpoint=str(folder), dataset=dataset_id, json=str(out / "dynamics_evaluation.json")
        )
    )
    return {
        horizon: {k: v["state_rmse_standardised"] for k, v in entry.items() if k != "starts"}
        for horizon, entry in report["horizons"].items()
    }


def _train_dynamics(config: DemoConfig, dataset_id: str, out: Path) -> dict:

    return train_dynamics(
        DynamicsTrainConfig(
            dataset=dataset_id,
            max_steps=config.dynamics_steps,
            evaluation_fraction=1 / config.episodes,
            seed=config.seed,
            run=RunConfig(out=str(out / "dynamics"), **asdict(config.compute)),
        )
    )


def _train_generator(config: DemoConfig, dataset_id: str, out: Path) -> dict:

    return train_generator(
        GeneratorTrainConfig(
            dataset=dataset_id,
            steps=config.generator_steps,
            batch_size=config.generator_batch_size,
            keypoint_steps=config.keypoint_steps,
            holdout_fraction=1 / config.episodes,
            checkpoint_every=config.generator_steps,
            sample_every=config.generator_steps,
            seed=config.seed,
            run=RunConfig(out=str(out / "generator"), **asdict(config.compute)),
        )
    )


def _evaluate_and_augment(config, dataset_id: str, models: _Models, out: Path, stages):
    """Held-out generator quality and the augmented dataset's card."""
    with _timed(stages, "generator evaluation"):
        quality = evaluate_generator(
            EvaluateGeneratorConfig(
                checkpoint=str(models.generator),
                dataset=dataset_id,
                horizons=(1, 5),
                max_episodes=config.evaluation_episodes,
                json=str(out / "generator_evaluation.json"),
                gif=str(out / "generator_evaluation.gif"),
                compute=config.compute,
            )
        )
    with _timed(stages, "augmentation"):
        augmented = augment(
            AugmentConfig(
                dataset=dataset_id,
                generator=str(models.generator),
                dynamics=str(models.dynamics),
                transitions=config.augment_transitions,
                seed=config.seed,
                compute=config.compute,
                force=True,
            )
        )
    return quality, augmented


def run_demo(config: DemoConfig) -> dict:
    """Runs the pipeline of the module docstring; returns the report (also in report.json)."""

    spec = get_task(config.task)
    out = _prepare(config)
    compute = resolve_compute(config.compute)
    stages: dict[str, float] = {}
    total_start = time.perf_counter()
    dataset_id = f"s2p/{spec.name}-random"
    # Episodes the zoo's models never saw; trained here, the held-out split does the same.
    entry = _zoo_entry(config)
    seed = config.seed + (HELD_OUT_SEED_OFFSET if entry is not None else 0)
    with minari_root(out / "datasets"):
        with _timed(stages, "dataset"):
            build_dataset(
                BuildConfig(
                    name=f"{spec.name}-random",
                    steps=config.episodes * spec.episode_steps,
                    image_size=config.image_size,
                    seed=seed,
                    force=True,
                )
            )
        models = _models(config, entry, dataset_id, out, stages)
        quality, augmented = _evaluate_and_augment(config, dataset_id, models, out, stages)
        # a generator with floor maps tracks its camera from the start frames' physics states
        with_physics = saved_config(models.generator).floor_maps
        data = load_offline_data(dataset_id, progress=False, with_physics=with_physics)
    with _timed(stages, "throughput"):
        real_rate, fps = _real_throughput(
            spec.env_id, config.image_size, config.throughput_steps, config.seed
        )
        synthetic_rates = {}
        for precision in _fast_precisions(compute.device):
            imagination = Imagination(
                models.dynamics,
                models.generator,
                data,
                task=spec.name,
                precision=precision,
                device=compute.device,
            )
            rates = _synthetic_throughput(
                imagination, config.vector_envs, config.throughput_steps, config.seed
            )
            synthetic_rates |= {f"{precision}_{mode}": rate for mode, rate in rates.items()}
    with _timed(stages, "real vs imagined rollout"):
        imagination = Imagination(
            models.dynamics,
            models.generator,
            data,
            task=spec.name,
            precision=compute.precision,
            device=compute.device,
        )
        held_out = _held_out_episode(models.generator, data)
        strip = _real_vs_imagined(imagination, data, held_out, config.rollout_steps, config.seed)
        save_gif(out / "real_vs_imagined.gif", strip, fps=fps, scale=2)
        save_strip(out / "real_vs_imagined.png", strip, max_frames=8)
    report = _report(config, quality, models, augmented, real_rate, synthetic_rates)
    report["compute"] = compute.describe()
    report["stage_seconds"] = stages
    report["total_seconds"] = round(time.perf_counter() - total_start, 2)
    write_json(out / REPORT_FILE, report)
    tqdm.write(
        f"[demo] PSNR {report['psnr']:.2f} (copy previous frame {report['copy_prev_psnr']:.2f}),"
        f" SSIM {report['ssim']:.3f}; synthetic {report['synthetic_steps_per_s']:.0f} "
        f"({report['synthetic_fastest_mode']}) vs real {real_rate:.0f} steps/s; models "
        f"{report['models']}; {report['total_seconds'] / 60:.1f} min"
    )
    return report


def _fast_precisions(device) -> list[str]:
    """fp32, and bf16 where ``device``, the imagination's, has it in hardware (emulated bf16
    is slower than fp32). Compiling the generator would cost more minutes than the demo's
    short rollouts win back."""
    return ["fp32", "bf16"] if bf16_is_fast(device) else ["fp32"]


def _report(config, quality, models: _Models, augmented, real_rate, synthetic_rates) -> dict:
    import torch

    spec = get_task(config.task)
    fastest = max(synthetic_rates, key=synthetic_rates.get)
    episode = quality["episode"]
    return {
        "task": spec.name,
        "env_id": spec.env_id,
        "models": models.sources,
        "psnr": episode["psnr"],
        "ssim": episode["ssim"],
        "copy_prev_psnr": episode["copy_prev_psnr"],
        "copy_prev_ssim": episode["copy_prev_ssim"],
        "copy_first_psnr": episode["copy_first_psnr"],
        "horizon_1_psnr": quality.get("horizon_1", {}).get("psnr"),
        "synthetic_steps_per_s": synthetic_rates[fastest],
        "synthetic_fastest_mode": fastest,
        "synthetic_steps_per_s_by_mode": synthetic_rates,
        "real_steps_per_s": real_rate,
        "synthetic_to_real_ratio": synthetic_rates[fastest] / real_rate,
        "dynamics_state_rmse": models.dynamics_error,
        "augmented_dataset": augmented["dataset_id"],
        "augmented_transitions": augmented["synthetic_transitions"],
        "augmented_uncertainty_mean": augmented["uncertainty_mean"],
        "generator_trained_here": models.sources["generator"] == "trained here",
        "generator_images_per_s": models.generator_images_per_s,
        "torch_threads": torch.get_num_threads(),
        "files": [
            REPORT_FILE,
            "real_vs_imagined.gif",
            "real_vs_imagined.png",
            "generator_evaluation.json",
            "generator_evaluation.gif",
            "datasets/",
        ],
        "config": asdict(config),
    }
