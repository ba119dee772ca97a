"""The paper's Table 1 experiment: one learner on real, real + S2P and 100k real data.

:func:`run_experiment` trains ``variants x seeds`` runs of :func:`s2p_gym.offline.train.train`,
each in ``<out>/<variant>/seed<k>/`` (its ``config.json``, ``eval.csv``, ``curve.png``,
``summary.json``), skipping runs that already finished and resuming interrupted ones, then
writes

- ``results.json``: every run's final score and each variant's mean and std over seeds;
- ``results.md``: the Markdown table of those numbers beside the paper's;
- ``curves.png``: mean normalised score over seeds (+- std band) against gradient steps, one
  line per variant, the paper's final value dashed in the same colour.

Variants (``variants="real,real+s2p,real100k"``):

- ``real``: the real dataset (the paper's 50k transitions);
- ``real+s2p``: batches of ``ratio`` real and ``1 - ratio`` synthetic transitions
  (:class:`s2p_gym.data.mixing.MixedSampler`; f = 0.5 as in the paper);
- ``real100k``: a real dataset of 100k transitions, the paper's reference for "as much real
  data as real + synthetic";
- ``s2p``: the imagined transitions of the synthetic dataset alone.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from s2p_gym.io import atomic_path, write_json
from s2p_gym.offline.train import BatchSource, Evaluator, OfflineTrainConfig, train
from s2p_gym.tasks import TASKS

__all__ = [
    "PAPER_TABLE1",
    "VARIANTS",
    "DatasetBatchSources",
    "ExperimentConfig",
    "load_dataset_source",
    "parse_dataset",
    "run_experiment",
]

VARIANTS = ("real", "real+s2p", "real100k", "s2p")

# Table 1 of the S2P paper (normalised scores; REFERENCE.md section 5), the cells quoted there:
# "real" = the algorithm on 50k real transitions, "real+s2p" = 50k real + 50k S2P, "real100k" =
# the parenthesised values, the algorithm on 100k real transitions.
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

_VERSION = re.compile(r"-v\d+$")

MakeBatchSource = Callable[[str, "ExperimentConfig"], BatchSource]


def parse_dataset(dataset: str) -> tuple[str, str]:
    """``"s2p/reacher-easy-random[-v0]"`` (or a dataset folder) -> ``("reacher-easy",
    "random")``; the kind is whatever follows the task (``"random-s2p"`` for synthetic ids)."""
    name = Path(dataset.rstrip("/")).name if os.sep in dataset.removeprefix("s2p/") else dataset
    name = _VERSION.sub("", name.removeprefix("s2p/"))
    for task in sorted(TASKS, key=len, reverse=True):  # "walker-walk" before "walker"
        if name.startswith(task + "-"):
            return task, name[len(task) + 1 :]
    raise ValueError(
        f"Cannot tell the task of dataset {dataset!r}: expected s2p/<task>-<kind> with a task "
        f"of {', '.join(TASKS)}."
    )


@dataclass
class ExperimentConfig:
    """Arguments of the Table 1 experiment: one learner, variants x seeds."""

    dataset: str = "s2p/reacher-easy-random"
    """The real dataset (Minari id, or a dataset folder): ``s2p/<task>-<kind>``."""
    algo: str = "iql"
    """Learner: ``bc``, ``iql`` or ``cql``."""
    variants: str = "real,real+s2p,real100k"
    """Comma-separated variants: ``real``, ``real+s2p``, ``real100k``, ``s2p``."""
    seeds: int = 3
    """Seeds per variant (seeds 0 .. seeds-1)."""
    steps: int = 100_000
    """Gradient steps per run."""
    out: str = ""
    """Experiment folder (default ``runs/offline/<task>-<kind>-<algo>``)."""
    synthetic_dataset: str = ""
    """The S2P dataset for ``real+s2p`` and ``s2p`` (default ``s2p/<task>-<kind>-s2p``)."""
    real100k_dataset: str = ""
    """A real dataset of 100k transitions (id or folder) for ``real100k``; required by it."""
    ratio: float = 0.5
    """Share f of real transitions in each ``real+s2p`` batch (paper: 0.5)."""
    batch_size: int = 128
    """Transitions per gradient step (paper: 128)."""
    hidden: int = 256
    """MLP width (paper: 1024; 256 is the CPU default)."""
    lr_q: float = 3e-4
    """Adam learning rate of encoder and critics (paper: 3e-4)."""
    lr_pi: float = 1e-4
    """Adam learning rate of the actor (paper: 1e-4)."""
    expectile: float = 0.7
    """IQL expectile."""
    temperature: float = 3.0
    """IQL inverse temperature."""
    cql_alpha: float = 1.0
    """CQL penalty weight."""
    frame_stack: int = 3
    """Frames per observation."""
    augment: bool = True
    """DrQ random-shift augmentation."""
    eval_every: int = 10_000
    """Gradient steps between evaluations."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
    device: str = "auto"
    """Torch device (``auto``: CUDA when available)."""
    threads: int = 1
    """Torch CPU threads per run."""

    def variant_list(self) -> list[str]:
        """The variants, validated, in the given order."""
        variants = [v.strip() for v in self.variants.split(",") if v.strip()]
        unknown = [v for v in variants if v not in VARIANTS]
        if unknown or not variants:
            raise ValueError(
                f"Unknown variants {unknown or self.variants!r}; choose from {', '.join(VARIANTS)}."
            )
        return list(dict.fromkeys(variants))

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
        return Path(self.out or f"runs/offline/{self.dataset_name}-{self.algo}")

    def synthetic_id(self) -> str:
        """The S2P dataset: given, or ``s2p/<task>-<kind>-s2p``."""
        return self.synthetic_dataset or f"s2p/{self.dataset_name}-s2p"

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
            f"{root}/s2p/{self.dataset_name}-v0 (a dataset folder is accepted as well as an id)."
        )

    def data_description(self, variant: str) -> str:
        """What a variant trains on, for the results table."""
        return {
            "real": self.dataset,
            "real+s2p": f"{self.dataset} + {self.synthetic_id()} (f = {self.ratio:g})",
            "real100k": self.real100k_dataset or "(not given)",
            "s2p": self.synthetic_id(),
        }[variant]

    def train_config(self, variant: str, seed: int) -> OfflineTrainConfig:
        """The :class:`OfflineTrainConfig` of one run (resuming whatever it left)."""
        del variant  # every variant trains with the same arguments; only the data differ
        return OfflineTrainConfig(
            task=self.task,
            algo=self.algo,
            steps=self.steps,
            batch_size=self.batch_size,
            lr_q=self.lr_q,
            lr_pi=self.lr_pi,
            hidden=self.hidden,
            expectile=self.expectile,
            temperature=self.temperature,
            cql_alpha=self.cql_alpha,
            frame_stack=self.frame_stack,
            augment=self.augment,
            eval_every=self.eval_every,
            eval_episodes=self.eval_episodes,
            seed=seed,
            device=self.device,
            threads=self.threads,
            resume=True,
        )


def load_dataset_source(dataset: str, progress: bool = True):
    """An :class:`~s2p_gym.data.loader.OfflineData` from a Minari id or a dataset folder."""
    from s2p_gym.data.loader import load_offline_data

    path = Path(dataset).expanduser()
    if path.is_dir():
        from minari import MinariDataset

        data_path = path / "data" if (path / "data").is_dir() else path
        return load_offline_data(MinariDataset(str(data_path)), progress=progress)
    return load_offline_data(dataset, progress=progress)


class DatasetBatchSources:
    """The default ``make_batch_source``: loads each dataset once, builds a variant's source.

    Runs go variant by variant, so datasets that the current variant does not use are
    dropped from the cache (a 64 px dataset of 50k transitions holds 0.6 GB of frames).
    """

    def __init__(self, progress: bool = True) -> None:
        self.progress = progress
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
        raise ValueError(f"Unknown variant {variant!r}; choose from {', '.join(VARIANTS)}.")

    def _load(self, dataset: str, config: ExperimentConfig):
        if dataset not in self._cache:
            try:
                self._cache[dataset] = load_dataset_source(dataset, self.progress)
            except FileNotFoundError as error:
                if dataset == config.synthetic_id():
                    raise FileNotFoundError(
                        f"S2P dataset {dataset} not found: build the augmented dataset of "
                        f"{config.dataset} first (README, augmentation) or pass "
                        "--synthetic-dataset."
                    ) from error
                raise
        return self._cache[dataset]

    def __call__(self, variant: str, config: ExperimentConfig) -> BatchSource:
        needed = self._datasets(variant, config)
        for dataset in list(self._cache):
            if dataset not in needed:
                del self._cache[dataset]
        if variant in ("real+s2p", "s2p"):
            # Imported here: the mixing module is not needed by the other variants.
            from s2p_gym.data.mixing import MixedSampler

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
    lines = [
        f"# Offline RL on {config.dataset_name}: {config.algo.upper()}",
        "",
        f"Final {metric} after {config.steps} gradient steps, mean +- std over seeds "
        f"(std with ddof 0); each seed evaluated on {config.eval_episodes} episodes of the real "
        "environment. Paper: Table 1 of the S2P paper (real = 50k real transitions, real+s2p = "
        "50k real + 50k S2P, real100k = the parenthesised values).",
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
    lines += [
        "",
        f"Learner: hidden {config.hidden}, batch {config.batch_size}, Adam {config.lr_q:g} (Q) / "
        f"{config.lr_pi:g} (pi), frame stack {config.frame_stack}, random shift "
        f"{'on' if config.augment else 'off'}; a small DrQ-style encoder trained end to end by "
        "the critic, not the paper's pretrained SLAC latent model, so scores are comparable in "
        "trend rather than to the decimal.",
        "",
    ]
    return "\n".join(lines)


def run_experiment(
    config: ExperimentConfig,
    make_batch_source: MakeBatchSource | None = None,
    evaluator: Evaluator | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Runs (or resumes) every variant x seed and writes the results; returns results.json.

    Args:
        config: The experiment.
        make_batch_source: ``(variant, config) -> batch source``; called once per run that
            still has to train (not for finished runs). Default: :class:`DatasetBatchSources`.
        evaluator: Passed to :func:`~s2p_gym.offline.train.train` (default: the real env).
        progress: Show progress bars.
    """
    variants = config.variant_list()
    if make_batch_source is None and "real100k" in variants:
        config.real100k_id()  # fail before training anything, naming the build command
    out = config.out_dir()
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "experiment.json", asdict(config))
    make_batch_source = make_batch_source or DatasetBatchSources(progress)
    table = PAPER_TABLE1.get((config.dataset_name, config.algo), {})

    results: dict[str, dict] = {}
    for variant in variants:
        summaries = []
        for seed in range(config.seeds):
            run_dir = out / variant / f"seed{seed}"
            summary_path = run_dir / "summary.json"
            if summary_path.is_file():
                summary = json.loads(summary_path.read_text())
                if progress:
                    print(f"{variant} seed {seed}: finished earlier, skipped")
            else:
                source = make_batch_source(variant, config)
                metadata = {
                    "variant": variant,
                    "data": config.data_description(variant),
                    "transitions": len(source) if hasattr(source, "__len__") else None,
                    "experiment": str(out),
                }
                summary = train(
                    config.train_config(variant, seed),
                    source,
                    run_dir,
                    evaluator=evaluator,
                    progress=progress,
                    metadata=metadata,
                )
            summaries.append(summary)
        finals = [
            s["final_normalized_score"]
            if s["final_normalized_score"] is not None
            else s["final_return_mean"]
            for s in summaries
        ]
        results[variant] = {
            "data": config.data_description(variant),
            "finished": len(summaries),
            "runs": [
                {
                    "seed": s["seed"],
                    "dir": str(out / variant / f"seed{s['seed']}"),
                    "steps": s["steps"],
                    "final_normalized_score": s["final_normalized_score"],
                    "final_return_mean": s["final_return_mean"],
                    "transitions": s.get("metadata", {}).get("transitions"),
                }
                for s in summaries
            ],
            "mean": float(np.mean(finals)) if finals else None,
            "std": float(np.std(finals)) if finals else None,
            "paper": table.get(variant),
            "curve": dict(zip(("steps", "mean", "std"), _aggregate_curve(summaries), strict=True)),
        }

    payload = {"config": asdict(config), "dataset": config.dataset_name, "variants": results}
    write_json(out / "results.json", payload)
    with atomic_path(out / "results.md", overwrite=True) as temp:
        temp.write_text(_results_markdown(config, results))
    _plot_curves(out / "curves.png", config, results)
    return payload


def _plot_curves(path: Path, config: ExperimentConfig, results: dict[str, dict]) -> None:
    from s2p_gym.plot import Series, line_plot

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
        title=f"{config.dataset_name}: {config.algo.upper()}, mean +- std over {config.seeds} "
        "seeds (dashed: paper)",
        xlabel="gradient steps",
        ylabel="normalised score" if scored else "return",
    )
