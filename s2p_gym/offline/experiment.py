"""The paper's Table 1 experiment: one learner on real, real + S2P and 100k real data.

:func:`run_experiment` trains ``variants x seeds`` runs of :func:`s2p_gym.offline.train.train`,
each in its own run folder ``<out>/<variant>/seed<k>/`` (its ``config.json``, ``eval.csv``,
``curve.png``, ``summary.json``, checkpoints), then writes

- ``results.json``: every run's final score and each variant's mean and std over seeds;
- ``results.md``: the Markdown table of those numbers beside the paper's;
- ``curves.png``: mean normalised score over seeds (+- std band) against gradient steps, one
  line per variant, the paper's final value dashed in the same colour.

With ``--resume`` it continues an experiment folder: finished runs are skipped, interrupted
ones resume from their newest checkpoint.

Variants (``--variants real real+s2p real100k``):

- ``real``: the real dataset (the paper's 50k transitions);
- ``real+s2p``: batches of ``ratio`` real and ``1 - ratio`` synthetic transitions
  (:class:`s2p_gym.data.mixing.MixedSampler`; f = 0.5 as in the paper);
- ``real100k``: a real dataset of 100k transitions, the paper's reference for "as much real
  data as real + synthetic";
- ``s2p``: the imagined transitions of the synthetic dataset alone;
- ``real+oracle``: as ``real+s2p``, with the same kind of imagined transitions rendered by
  MuJoCo instead of the generator (``s2p-gym augment --oracle``; reacher, cartpole,
  ball-in-cup): what the generator's image errors cost, apart from the dynamics model's;
- ``real+imagined`` (``--observation state`` only): as ``real+s2p``, mixed with Algorithm 1's
  imagined states without any frame (``s2p-gym augment --states-only``): whether model-based
  augmentation helps at all, the effect S2P carries into pixels.

Observations (``--observation``): ``pixels`` trains on frames (end to end, or in a latent
model's space with ``--latent-model``); ``state`` trains on the datasets' state vectors and
scores on the real env's state observations, the rungs of the ladder that ask whether the
learner is sound and whether imagined transitions help before any picture is drawn. On
states, ``real+s2p`` and ``real+oracle`` read the same imagined states (their frames are
not used).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np

from s2p_gym.config import Inline, Positional, shown_as
from s2p_gym.data.identity import data_identity
from s2p_gym.data.ids import STATES_SUFFIX, DatasetId
from s2p_gym.data.loader import load_offline_data
from s2p_gym.data.mixing import MixedSampler
from s2p_gym.data.versions import current_id, current_version
from s2p_gym.devices import resolve_device
from s2p_gym.executors import ExecutorConfig, ordered_map
from s2p_gym.io import atomic_path, write_json
from s2p_gym.offline.algorithms import PIXEL_ENCODER_SETTINGS
from s2p_gym.offline.latent_features import (
    LatentData,
    cached_features,
    load_representation,
    representation_identity,
    representation_kind,
)
from s2p_gym.offline.train import (
    BatchSource,
    Evaluator,
    OfflineTrainConfig,
    latent_evaluator,
    state_evaluator,
    train,
)
from s2p_gym.plot import Series, line_plot
from s2p_gym.training import distributed
from s2p_gym.training.run import RunConfig

__all__ = [
    "PAPER_TABLE1",
    "VARIANTS",
    "Variant",
    "DatasetBatchSources",
    "ExperimentConfig",
    "load_dataset_source",
    "parse_dataset",
    "run_experiment",
]

Observation = Literal["pixels", "state"]
"""What the learners see: frames (or their latent features), or the state vectors."""
Variant = Literal["real", "real+s2p", "real100k", "s2p", "real+oracle", "real+imagined"]
"""The data a run of the experiment trains on (see the module docstring)."""
VARIANTS: tuple[Variant, ...] = (
    "real",
    "real+s2p",
    "real100k",
    "s2p",
    "real+oracle",
    "real+imagined",
)

# Table 1 of the S2P paper (normalised scores): "real" = the algorithm on 50k real
# transitions, "real+s2p" = 50k real + 50k S2P, "real100k" = the parenthesised values, the
# algorithm on 100k real transitions.
PAPER_TABLE1: dict[tuple[str, str], dict[str, float]] = {
    ("reacher-easy-random", "iql"): {"real": 33.75, "real+s2p": 70.45, "real100k": 55.33},
    ("reacher-easy-random", "cql"): {"real": 52.32, "real+s2p": 75.01, "real100k": 81.48},
    ("cartpole-swingup-random", "iql"): {"real": 24.52, "real+s2p": 38.59, "real100k": 29.10},
    ("cartpole-swingup-random", "cql"): {"real": 27.67, "real+s2p": 32.93, "real100k": 42.12},
    ("ball-in-cup-catch-random", "iql"): {"real": 74.77, "real+s2p": 82.28, "real100k": 80.39},
    ("ball-in-cup-catch-random", "cql"): {"real": 84.87, "real+s2p": 92.81, "real100k": 91.61},
    ("cheetah-run-mixed", "iql"): {"real": 41.68, "real+s2p": 88.53, "real100k": 70.44},
    ("cheetah-run-mixed", "cql"): {"real": 92.63, "real+s2p": 93.16, "real100k": 93.48},
    ("cheetah-run-expert", "iql"): {"real": 79.89, "real+s2p": 87.18, "real100k": 88.89},
    ("cheetah-run-expert", "cql"): {"real": 94.20, "real+s2p": 96.28, "real100k": 95.54},
    ("walker-walk-expert", "iql"): {"real": 94.34, "real+s2p": 94.97, "real100k": 94.35},
    ("walker-walk-expert", "cql"): {"real": 95.43, "real+s2p": 97.97, "real100k": 98.47},
}

MakeBatchSource = Callable[[str, "ExperimentConfig"], BatchSource]


def parse_dataset(dataset: str) -> tuple[str, str]:
    """``"s2p/reacher-easy-random[-v0]"`` (or a dataset folder) -> ``("reacher-easy",
    "random")``; the kind is whatever follows the task (``"random-s2p"`` for synthetic ids).
    A states-only build names the cell of its pixel build (``s2p/reacher-easy-random-states``
    -> ``"random"``): the same recipe, the same transitions, without the frames."""
    parsed = DatasetId.from_id_or_folder(dataset)
    kind = parsed.name.removeprefix(f"{parsed.task}-").replace(STATES_SUFFIX, "", 1)
    return parsed.task, kind


OUT_TEMPLATE = "runs/offline/{dataset}-{algo}"
"""The default experiment folder; ``{dataset}`` (``<task>-<kind>``) and ``{algo}`` are filled in."""


@dataclass
class ExperimentConfig:
    """One cell of the paper's Table 1: one learner on each variant's data, over seeds."""

    dataset: Annotated[Positional[str], shown_as("DATASET")]
    """The real dataset (Minari id, or a dataset folder): ``s2p/<task>-<kind>``."""
    variants: tuple[Variant, ...] = ("real", "real+s2p", "real100k")
    """Variants to train, in this order: real, real+s2p, real100k, s2p."""
    seeds: int = 3
    """Seeds per variant (seeds 0 .. seeds-1)."""
    synthetic_dataset: str | None = None
    """The S2P dataset for ``real+s2p`` and ``s2p`` (unset: ``s2p/<task>-<kind>-s2p``)."""
    real100k_dataset: str | None = None
    """A real dataset of 100k transitions (id or folder) for ``real100k``; required by it."""
    oracle_dataset: str | None = None
    """The oracle's augmented dataset (``s2p-gym augment --oracle --name ...``, a versioned id)
    for ``real+oracle``; required by it."""
    imagined_dataset: str | None = None
    """The states-only augmentation (``s2p-gym augment --states-only``) for
    ``real+imagined`` (unset: ``s2p/<task>-<kind>-states-s2p``, that command's default)."""
    ratio: float = 0.5
    """Share f of real transitions in each mixed batch (``real+s2p``, ``real+oracle``,
    ``real+imagined``; paper: 0.5)."""
    observation: Observation = "pixels"
    """``pixels``: frames (end to end, or through ``latent_model``); ``state``: the datasets'
    state vectors, scored on the real env's states (see the module docstring)."""
    latent_model: str | None = None
    """Run folder of a pretrained representation: the latent model (``s2p-gym train latent``,
    the paper's protocol, appendix B) or a state encoder (``s2p-gym train state-encoder``,
    the state each frame stack shows). The learners train on its features, every dataset's
    frames encoded once and cached, and act through it. Unset: end to end on frame-stacked
    pixels."""
    report_only: bool = False
    """Train nothing: write results.json, results.md and curves.png from the runs finished so
    far (a sweep still running, or cut short), each variant over the seeds it has."""
    workers: int = 1
    """Runs trained at once, each in a process of its own (or a Ray actor), with the run's
    ``threads``; 1 trains them one after another in this process."""
    parallel: Inline[ExecutorConfig] = field(default_factory=ExecutorConfig)
    """Where the workers run: this machine's processes, or a Ray cluster (each run a job,
    its datasets loaded once per worker)."""
    train: Inline[OfflineTrainConfig] = field(default_factory=OfflineTrainConfig)
    """The learner, its settings and the schedule, the same for every run."""
    run: Inline[RunConfig] = field(default_factory=lambda: RunConfig(out=OUT_TEMPLATE, threads=1))
    """The experiment folder (``{dataset}`` and ``{algo}`` in it are filled in), and the
    resume flag, device and threads of every run."""

    def __post_init__(self) -> None:
        unknown = [variant for variant in self.variants if variant not in VARIANTS]
        if unknown or not self.variants or len(set(self.variants)) < len(self.variants):
            raise ValueError(
                f"Expected distinct variants of {', '.join(VARIANTS)}, got "
                f"{' '.join(self.variants) or 'none'}."
            )
        if self.seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {self.seeds}.")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}.")
        if not 0.0 <= self.ratio <= 1.0:
            raise ValueError(f"ratio is a share of each batch, in [0, 1]; got {self.ratio}.")
        if self.observation not in ("pixels", "state"):
            raise ValueError(f"observation is pixels or state, got {self.observation!r}.")
        if self.observation == "state" and self.latent_model is not None:
            raise ValueError(
                "A latent model encodes frames; with --observation state the learners read the "
                "states: drop --latent-model, or train on pixels."
            )
        if "real+imagined" in self.variants and self.observation != "state":
            raise ValueError(
                "real+imagined mixes in imagined states, which have no frames: pass "
                "--observation state (on pixels, real+s2p and real+oracle are its variants)."
            )
        parse_dataset(self.dataset)  # a dataset the runner cannot name fails here

    @property
    def task(self) -> str:
        """The task of the real dataset."""
        return parse_dataset(self.dataset)[0]

    @property
    def dataset_name(self) -> str:
        """``<task>-<kind>`` of the real dataset (the key of :data:`PAPER_TABLE1`)."""
        task, kind = parse_dataset(self.dataset)
        return f"{task}-{kind}"

    def out_dir(self) -> Path:
        """The experiment folder."""
        out = self.run.out.replace("{dataset}", self.dataset_name)
        return Path(out.replace("{algo}", self.train.algo))

    def run_config(self, variant: Variant, seed: int) -> RunConfig:
        """The run folder and settings of one run."""
        return dataclasses.replace(self.run, out=str(self.out_dir() / variant / f"seed{seed}"))

    def synthetic_id(self) -> str:
        """The S2P dataset: given, or ``s2p/<task>-<kind>-s2p``."""
        return self.synthetic_dataset or f"s2p/{self.dataset_name}-s2p"

    def imagined_id(self) -> str:
        """The states-only augmentation: given, or ``s2p/<task>-<kind>-states-s2p``."""
        if self.imagined_dataset:
            return self.imagined_dataset
        source = DatasetId.from_id_or_folder(self.dataset)
        imagined = dataclasses.replace(source, states_only=True, augmented=True, version=None)
        return str(imagined)

    def real100k_id(self) -> str:
        """The 100k-transition real dataset; a clear error says how to make one."""
        if self.real100k_dataset:
            return self.real100k_dataset
        root = "runs/datasets-100k"
        raise ValueError(
            "The real100k variant needs --real100k-dataset, a real dataset of 100k transitions. "
            "Dataset ids do not carry their size (s2p/<task>-<kind>), so build it into a "
            f"Minari root of its own:\n  MINARI_DATASETS_PATH={root} s2p-gym datasets build "
            f"{self.dataset_name} --steps 100000\nthen pass --real100k-dataset "
            f"{root}/{current_id(self.dataset)} (a dataset folder is accepted as well as an id)."
        )

    def oracle_id(self) -> str:
        """The oracle's augmented dataset; a clear error says how to make one."""
        if self.oracle_dataset:
            return self.oracle_dataset
        name = f"s2p/{self.dataset_name}-oracle"
        raise ValueError(
            "The real+oracle variant needs --oracle-dataset, the same augmentation rendered by "
            f"MuJoCo:\n  s2p-gym augment --dataset {self.dataset} --oracle --name {name}\nthen "
            f"pass --oracle-dataset {name}-v{current_version(self.dataset)}."
        )

    def data_description(self, variant: Variant) -> str:
        """What a variant trains on, for the results table."""
        return {
            "real": self.dataset,
            "real+s2p": f"{self.dataset} + {self.synthetic_id()} (f = {self.ratio:g})",
            "real100k": self.real100k_dataset or "(not given)",
            "s2p": self.synthetic_id(),
            "real+oracle": f"{self.dataset} + {self.oracle_dataset or '(not given)'} "
            f"(f = {self.ratio:g})",
            "real+imagined": f"{self.dataset} + {self.imagined_id()} (f = {self.ratio:g})",
        }[variant]


def load_dataset_source(dataset: str, progress: bool = True, with_frames: bool = True):
    """An :class:`~s2p_gym.data.loader.OfflineData` from a Minari id or a dataset folder
    (without its frames for ``with_frames=False``: learners on states never read them)."""
    return load_offline_data(dataset, progress=progress, with_frames=with_frames)


class DatasetBatchSources:
    """The default ``make_batch_source``: loads each dataset once, builds a variant's source.

    Runs go variant by variant, so datasets that the current variant does not use are
    dropped from the cache (a 64 px dataset of 50k transitions holds 0.6 GB of frames).
    """

    def __init__(
        self,
        progress: bool = True,
        latent_model: str | None = None,
        device: str = "auto",
        observation: Observation = "pixels",
    ) -> None:
        self.progress, self.latent_model, self.device = progress, latent_model, device
        """``device``: where the latent model encodes the frames (the runs' device)."""
        self.observation = observation
        self._cache: dict[str, Any] = {}

    def _datasets(self, variant: str, config: ExperimentConfig) -> list[str]:
        if variant == "real":
            return [config.dataset]
        if variant == "real+s2p":
            return [config.dataset, config.synthetic_id()]
        if variant == "real100k":
            return [config.real100k_id()]  # raises, naming the build command, when unset
        if variant == "s2p":
            return [config.synthetic_id()]
        if variant == "real+oracle":
            return [config.dataset, config.oracle_id()]
        if variant == "real+imagined":
            return [config.dataset, config.imagined_id()]
        raise ValueError(f"Unknown variant {variant!r}; choose from {', '.join(VARIANTS)}.")

    def _load(self, dataset: str, config: ExperimentConfig):
        if dataset not in self._cache:
            try:
                with_frames = self.observation != "state"
                data = load_dataset_source(dataset, self.progress, with_frames=with_frames)
                if self.observation == "state":
                    data = LatentData(data, data.states)  # the states are the features
                elif self.latent_model is not None:
                    features = cached_features(self.latent_model, dataset, device=self.device)
                    data = LatentData(data, features)
                self._cache[dataset] = data
            except FileNotFoundError as error:
                if dataset == config.synthetic_id():
                    raise FileNotFoundError(
                        f"S2P dataset {dataset} not found: build the augmented dataset of "
                        f"{config.dataset} first (README, augmentation) or pass "
                        "--synthetic-dataset."
                    ) from error
                if dataset == config.imagined_id():
                    name = f" --name {dataset}" if config.imagined_dataset else ""
                    raise FileNotFoundError(
                        f"Imagined states {dataset} not found: make them with s2p-gym augment "
                        f"--dataset {config.dataset} --states-only{name}, or pass another "
                        "--imagined-dataset."
                    ) from error
                raise
        return self._cache[dataset]

    def __call__(self, variant: str, config: ExperimentConfig) -> BatchSource:
        needed = self._datasets(variant, config)
        for dataset in list(self._cache):
            if dataset not in needed:
                del self._cache[dataset]
        if variant in ("real+s2p", "s2p", "real+oracle", "real+imagined"):
            if variant == "s2p":
                # An augmented dataset also stores the real context frames (and transitions)
                # in front of each rollout; a real share of 0 draws the imagined ones only.
                synthetic = self._load(needed[0], config)
                return MixedSampler(synthetic, synthetic, 0.0)
            real, synthetic = (self._load(d, config) for d in needed)
            return MixedSampler(real, synthetic, config.ratio)
        return self._load(needed[0], config)


def _aggregate_curve(summaries: list[dict]) -> tuple[list[float], list[float], list[float]]:
    """Mean and std over seeds of the score at the steps every seed evaluated."""
    by_step: dict[float, list[float]] = {}
    for summary in summaries:
        for row in summary["evaluations"]:
            value = row["normalized_score"]
            value = row["return_mean"] if value is None else value
            by_step.setdefault(row["step"], []).append(value)
    steps = sorted(s for s, values in by_step.items() if len(values) == len(summaries))
    means = [float(np.mean(by_step[s])) for s in steps]
    stds = [float(np.std(by_step[s])) for s in steps]
    return steps, means, stds


def _format_score(mean: float | None, std: float | None) -> str:
    if mean is None:
        return "-"
    return f"{mean:.2f} +- {std:.2f}"


def _results_markdown(config: ExperimentConfig, variants: dict[str, dict]) -> str:
    scored = all(
        run["final_normalized_score"] is not None
        for entry in variants.values()
        for run in entry["runs"]
    )
    metric = "normalised score" if scored else "return"
    train_config = config.train
    lines = [
        f"# Offline RL on {config.dataset_name}: {train_config.algo.upper()}",
        "",
        f"Final {metric} after {train_config.steps} gradient steps, mean +- std over seeds "
        f"(std with ddof 0); each seed evaluated on {train_config.eval_episodes} episodes of "
        "the real environment. Paper: Table 1 of the S2P paper (real = 50k real transitions, "
        "real+s2p = 50k real + 50k S2P, real100k = the parenthesised values).",
        "",
        "| variant | data | seeds | ours | paper |",
        "|---|---|---|---|---|",
    ]
    for variant, entry in variants.items():
        paper = entry["paper"]
        lines.append(
            f"| {variant} | {entry['data']} | {entry['finished']}/{config.seeds} | "
            f"{_format_score(entry['mean'], entry['std'])} | "
            f"{'-' if paper is None else f'{paper:.2f}'} |"
        )
    learner = asdict(train_config.learner())
    if config.latent_model is not None or config.observation == "state":  # no pixel encoder
        learner = {k: v for k, v in learner.items() if k not in PIXEL_ENCODER_SETTINGS}
    settings = ", ".join(
        f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in learner.items()
    )
    if config.observation == "state":
        protocol = "on the datasets' state vectors, scored on the real env's states."
    elif config.latent_model is None:
        protocol = (
            f"frame stack {train_config.frame_stack}. A small DrQ-style encoder trained end to "
            "end by the critic, not the paper's pretrained SLAC latent model, so scores are "
            "comparable in trend rather than to the decimal."
        )
    elif _recorded_representation_kind(config) == "state encoder":
        protocol = (
            f"on the states the pretrained state encoder {config.latent_model} reads from each "
            "frame stack (features encoded once)."
        )
    else:
        protocol = (
            f"in the latent space of the pretrained model {config.latent_model} (features "
            "encoded once, the paper's protocol)."
        )
    lines += ["", f"Learner: {settings}; batch {train_config.batch_size}, {protocol}", ""]
    return "\n".join(lines)


def _train_or_reuse(
    config: ExperimentConfig,
    variant: Variant,
    seed: int,
    make_batch_source: MakeBatchSource,
    evaluator: Evaluator | None,
) -> dict[str, Any]:
    """The summary of one run: trained (or resumed) now, or read if it finished earlier."""
    earlier = _earlier_summary(config, variant, seed)
    if earlier is not None:
        return earlier
    run_config = config.run_config(variant, seed)
    source = make_batch_source(variant, config)
    metadata = {
        "variant": variant,
        "data": config.data_description(variant),
        "transitions": len(source) if hasattr(source, "__len__") else None,
        "experiment": str(config.out_dir()),
        "latent_model": config.latent_model,
        "representation": _recorded_representation_kind(config),
        "observation": config.observation,
    }
    if evaluator is None and config.observation == "state":
        evaluator = state_evaluator(config.train, config.task, seed)
    elif evaluator is None and config.latent_model is not None:
        model = load_representation(config.latent_model, resolve_device(config.run.device))
        evaluator = latent_evaluator(config.train, config.task, seed, model)
    return train(config.train, source, run_config, config.task, seed, evaluator, metadata=metadata)


def _variant_results(config: ExperimentConfig, variant: Variant, summaries: list[dict]) -> dict:
    """A variant's runs, mean and std of their final scores, its curve and the paper's cell."""
    finals = [
        s["final_return_mean"]
        if s["final_normalized_score"] is None
        else s["final_normalized_score"]
        for s in summaries
    ]
    runs = [
        {
            "seed": s["seed"],
            "dir": str(config.out_dir() / variant / f"seed{s['seed']}"),
            "steps": s["steps"],
            "final_normalized_score": s["final_normalized_score"],
            "final_return_mean": s["final_return_mean"],
            "transitions": s.get("metadata", {}).get("transitions"),
            # each seed's curve, so that a report needs no run folder (late means, plots)
            "evaluations": [
                {key: row[key] for key in ("step", "normalized_score", "return_mean")}
                for row in s["evaluations"]
            ],
        }
        for s in summaries
    ]
    curve = dict(zip(("steps", "mean", "std"), _aggregate_curve(summaries), strict=True))
    return {
        "data": config.data_description(variant),
        "finished": len(summaries),
        "runs": runs,
        "mean": float(np.mean(finals)) if finals else None,
        "std": float(np.std(finals)) if finals else None,
        "paper": PAPER_TABLE1.get((config.dataset_name, config.train.algo), {}).get(variant),
        "curve": curve,
    }


RESUMABLE_SETTINGS = frozenset(
    {"report_only", "workers", "parallel", "run.resume", "run.device", "run.threads"}
    | {"run.max_minutes", "run.out", "variants", "seeds"}
)
"""Settings that say how an experiment runs, where its folder is, or how many runs it holds,
not what a run trains: ``--resume`` may change them (more variants or seeds grow the
experiment: the ladder adds a rung's variant to the runs of the rungs before it; a folder
copied to another machine resumes there). Every other setting must match the experiment's
record, or its seeds would mix settings."""
VARIANT_DATASETS = {
    "synthetic_dataset": ("real+s2p", "s2p"),
    "real100k_dataset": ("real100k",),
    "oracle_dataset": ("real+oracle",),
    "imagined_dataset": ("real+imagined",),
}
"""The settings that only some variants read: free to set while the record has none of them."""


def _with_recorded_datasets(config: ExperimentConfig) -> ExperimentConfig:
    """On ``--resume`` (or ``--report-only``), a variant's dataset left unset takes the one
    the folder's record holds: a resume that asks for other variants need not repeat them."""
    record = config.out_dir() / "experiment.json"
    if not (config.run.resume or config.report_only) or not record.is_file():
        return config
    saved = json.loads(record.read_text())
    recorded = {
        name: saved[name]
        for name in VARIANT_DATASETS
        if getattr(config, name) is None and saved.get(name) is not None
    }
    return dataclasses.replace(config, **recorded) if recorded else config


def _flat_settings(settings: dict, prefix: str = "") -> dict[str, Any]:
    """``{"run.out": ..., "train.iql.hidden": ...}`` of a nested config dict, JSON-normalised
    (tuples as lists), without :data:`RESUMABLE_SETTINGS`."""
    flat: dict[str, Any] = {}
    for key, value in json.loads(json.dumps(settings)).items():
        name = f"{prefix}{key}"
        if name in RESUMABLE_SETTINGS:
            continue
        if isinstance(value, dict):
            flat |= _flat_settings(value, f"{name}.")
        else:
            flat[name] = value
    return flat


def _start_experiment(config: ExperimentConfig) -> Path:
    """The experiment folder, made or, with ``--resume``, checked to hold this experiment."""
    out = config.out_dir()
    record = out / "experiment.json"
    if not distributed.is_main():  # rank 0 checks and writes the record
        distributed.barrier()
        return out
    if record.is_file():
        if not config.run.resume:
            raise FileExistsError(
                f"{out} holds an experiment; pass --resume to continue it (finished runs are "
                "skipped, interrupted ones resume), or choose another --out."
            )
        saved_record = json.loads(record.read_text())
        asked_record = _record(config)
        if "representation" not in saved_record:  # recorded before the weights' hash was
            saved_record["representation"] = asked_record["representation"]
        _share_unknown_identities(saved_record, asked_record)
        saved, asked = _flat_settings(saved_record), _flat_settings(asked_record)
        for name, readers in VARIANT_DATASETS.items():
            if not set(readers) & set(saved_record["variants"]):
                for flat in (saved, asked):
                    for key in [k for k in flat if k == name or k.startswith(f"data.{name}.")]:
                        del flat[key]
        differ = sorted(
            name for name in saved.keys() | asked.keys() if saved.get(name) != asked.get(name)
        )
        if differ:
            details = "; ".join(
                f"{name}: saved {saved.get(name)!r}, asked {asked.get(name)!r}" for name in differ
            )
            other_data = ""
            if any(name.startswith("data.") for name in differ):
                other_data = (
                    " The data.* entries say that a dataset is not the build the finished "
                    "runs trained on: rebuild it as the record says, or start another --out."
                )
            raise ValueError(
                f"{out} holds an experiment with other settings ({details}). Resume it with "
                f"its own settings (experiment.json), or choose another --out.{other_data}"
            )
        # What the folder holds: every variant and seed ever asked.
        grown = json.loads(json.dumps(asked_record))
        grown["variants"] = list(dict.fromkeys([*saved_record["variants"], *config.variants]))
        grown["seeds"] = max(saved_record["seeds"], config.seeds)
        if grown != saved_record:
            write_json(record, grown)
    else:
        out.mkdir(parents=True, exist_ok=True)
        write_json(record, _record(config))
    distributed.barrier()
    return out


def _record(config: ExperimentConfig) -> dict[str, Any]:
    """``experiment.json``: the settings, the identity of the representation the learners
    read (its kind and weights' hash: a model retrained in the same folder is another one) and
    that of every dataset they read (:func:`~s2p_gym.data.identity.data_identity`: a dataset
    rebuilt from other models or policies under the same id is another one)."""
    representation = None
    if config.latent_model is not None:
        representation = representation_identity(config.latent_model)
    return {**asdict(config), "representation": representation, "data": _data_identities(config)}


def _data_identities(config: ExperimentConfig) -> dict[str, dict | None]:
    """The identity of the real dataset and of each variant's own dataset, by setting name;
    ``None`` for one without a local card."""
    identities = {"dataset": data_identity(config.dataset)}
    read = {  # the ids the default batch sources read (real100k and the oracle's have none)
        "synthetic_dataset": config.synthetic_id(),
        "real100k_dataset": config.real100k_dataset,
        "oracle_dataset": config.oracle_dataset,
        "imagined_dataset": config.imagined_id(),
    }
    for name, readers in VARIANT_DATASETS.items():
        if set(readers) & set(config.variants):
            identities[name] = data_identity(read[name]) if read[name] else None
    return identities


def _share_unknown_identities(saved: dict, asked: dict) -> None:
    """Only identities known on both sides are compared: where one side has none (a record
    written before records named their data, a dataset not on this machine, a variant not
    asked this time), it takes the other's."""
    saved_data, asked_data = saved.setdefault("data", {}), asked["data"]
    for name in saved_data.keys() | asked_data.keys():
        if saved_data.get(name) is None:
            saved_data[name] = asked_data.get(name)
        if asked_data.get(name) is None:
            asked_data[name] = saved_data.get(name)


def _recorded_representation_kind(config: ExperimentConfig) -> str | None:
    """The representation's kind as the experiment recorded it (its folder may be gone from
    a machine that only writes the report), else as its folder says."""
    if config.latent_model is None:
        return None
    record = config.out_dir() / "experiment.json"
    recorded = json.loads(record.read_text()).get("representation") if record.is_file() else None
    return recorded["kind"] if recorded else representation_kind(config.latent_model)


def run_experiment(
    config: ExperimentConfig,
    make_batch_source: MakeBatchSource | None = None,
    evaluator: Evaluator | None = None,
) -> dict[str, Any]:
    """Runs (or, with ``--resume``, continues) every variant x seed and writes the results;
    returns what ``results.json`` holds.

    Args:
        config: The experiment.
        make_batch_source: ``(variant, config) -> batch source``; called once per run that
            still has to train (not for finished runs). Default: :class:`DatasetBatchSources`.
        evaluator: Passed to :func:`~s2p_gym.offline.train.train` (default: the real env).

    Raises:
        FileExistsError: The experiment folder holds an experiment and ``resume`` is off.
    """
    config = _with_recorded_datasets(config)
    jobs = [(variant, seed) for variant in config.variants for seed in range(config.seeds)]
    if config.report_only:
        out = config.out_dir()
        if not (out / "experiment.json").is_file():
            raise FileNotFoundError(f"{out} holds no experiment to report on.")
        recorded, jobs, summaries = _recorded_runs(config, out, {})
        return _write_results(recorded, out, jobs, summaries)
    if make_batch_source is None and "real100k" in config.variants:
        config.real100k_id()  # fail before training anything, naming the build command
    if make_batch_source is None and "real+oracle" in config.variants:
        config.oracle_id()
    # Under torchrun the ranks wait for rank 0's record: their process group must exist first.
    device = distributed.init(resolve_device(config.run.device))
    out = _start_experiment(config)
    if config.workers == 1 and config.parallel.executor == "local":
        make_batch_source = make_batch_source or DatasetBatchSources(
            latent_model=config.latent_model, device=str(device), observation=config.observation
        )
        summaries = [
            _train_or_reuse(config, variant, seed, make_batch_source, evaluator)
            for variant, seed in jobs
        ]
    else:
        if make_batch_source is not None or evaluator is not None:
            raise ValueError(
                "Batch sources and evaluators of your own run in this process: pass workers=1 "
                "with them (the workers build the default ones)."
            )
        summaries = _train_in_workers(config, jobs)
    if not distributed.is_main():  # under torchrun, rank 0 holds the scores and writes them
        return {}
    recorded, jobs, summaries = _recorded_runs(config, out, dict(zip(jobs, summaries, strict=True)))
    return _write_results(recorded, out, jobs, summaries)


def _recorded_runs(
    config: ExperimentConfig, out: Path, trained: dict[tuple[Variant, int], dict]
) -> tuple[ExperimentConfig, list[tuple[Variant, int]], list[dict]]:
    """What the results report: every finished run of the variants and seeds the folder's
    record holds, so that a resume asking for fewer of them keeps the others."""
    record = json.loads((out / "experiment.json").read_text())
    recorded = dataclasses.replace(
        config, variants=tuple(record["variants"]), seeds=int(record["seeds"])
    )
    # A run stopped by --max-minutes is not finished: --resume continues it, the results wait.
    runs = {job: s for job, s in trained.items() if _has_all_steps(config, s)}
    for variant in recorded.variants:
        for seed in range(recorded.seeds):
            if (variant, seed) not in runs:
                summary = _finished_summary(recorded, variant, seed)
                if summary is not None:
                    runs[variant, seed] = summary
    jobs = [(v, s) for v in recorded.variants for s in range(recorded.seeds) if (v, s) in runs]
    return recorded, jobs, [runs[job] for job in jobs]


def _finished_summary(config: ExperimentConfig, variant: Variant, seed: int) -> dict | None:
    """The summary of a run that trained all its steps (None for one not begun, or stopped
    early by ``--max-minutes``, which ``--resume`` continues)."""
    path = Path(config.run_config(variant, seed).out) / "summary.json"
    if not path.is_file():
        return None
    summary = json.loads(path.read_text())
    return summary if _has_all_steps(config, summary) else None


def _has_all_steps(config: ExperimentConfig, summary: dict) -> bool:
    return summary["steps"] >= config.train.steps


def _earlier_summary(config: ExperimentConfig, variant: Variant, seed: int) -> dict | None:
    """A run's summary when ``--resume`` skips it, having finished earlier."""
    summary = _finished_summary(config, variant, seed) if config.run.resume else None
    if summary is not None:
        print(f"{variant} seed {seed}: finished earlier, skipped")
    return summary


def _write_results(
    config: ExperimentConfig, out: Path, jobs: list[tuple[Variant, int]], summaries: list[dict]
) -> dict[str, Any]:
    """results.json, results.md and curves.png of the runs' summaries; returns the payload."""
    results = {}
    for variant in config.variants:
        of_variant = [s for (v, _), s in zip(jobs, summaries, strict=True) if v == variant]
        if of_variant:
            results[variant] = _variant_results(config, variant, of_variant)

    payload = {
        "config": asdict(config),
        "dataset": config.dataset_name,
        "observation": config.observation,
        "variants": results,
    }
    write_json(out / "results.json", payload)
    with atomic_path(out / "results.md", overwrite=True) as temp:
        temp.write_text(_results_markdown(config, results))
    _plot_curves(out / "curves.png", config, results)
    return payload


_WORKER: dict[str, Any] = {}
"""A worker's batch sources, built once and reused by the runs it trains."""


def _init_worker(latent_model: str | None, device: str, observation: Observation) -> None:
    _WORKER["sources"] = DatasetBatchSources(False, latent_model, device, observation)


def _train_job(job: tuple[ExperimentConfig, Variant, int]) -> dict[str, Any]:
    config, variant, seed = job
    return _train_or_reuse(config, variant, seed, _WORKER["sources"], None)


def _train_in_workers(config: ExperimentConfig, jobs: list[tuple[Variant, int]]) -> list[dict]:
    """Every run's summary, the unfinished runs trained by ``config.workers`` workers (finished
    ones read here, not sent)."""
    summaries: dict[tuple[Variant, int], dict] = {}
    pending = []
    for variant, seed in jobs:
        earlier = _earlier_summary(config, variant, seed)
        if earlier is not None:
            summaries[variant, seed] = earlier
        else:
            pending.append((config, variant, seed))
    trained = ordered_map(
        _train_job,
        pending,
        config.workers,
        config.parallel,
        _init_worker,
        (config.latent_model, config.run.device, config.observation),
        device=config.run.device,
    )
    for (_, variant, seed), summary in zip(pending, trained, strict=True):
        score = summary.get("final_normalized_score")
        print(f"{variant} seed {seed}: trained, final score {score}")
        summaries[variant, seed] = summary
    return [summaries[job] for job in jobs]


def _plot_curves(path: Path, config: ExperimentConfig, results: dict[str, dict]) -> None:

    series = [
        Series(
            f"{variant} (paper {entry['paper']:.1f})" if entry["paper"] is not None else variant,
            entry["curve"]["steps"],
            entry["curve"]["mean"],
            std=entry["curve"]["std"],
            reference=entry["paper"],
        )
        for variant, entry in results.items()
    ]
    scored = all(
        run["final_normalized_score"] is not None
        for entry in results.values()
        for run in entry["runs"]
    )
    line_plot(
        path,
        series,
        title=f"{config.dataset_name}: {config.train.algo.upper()}, mean +- std over "
        f"{config.seeds} "
        "seeds (dashed: paper)",
        xlabel="gradient steps",
        ylabel="normalised score" if scored else "return",
    )
