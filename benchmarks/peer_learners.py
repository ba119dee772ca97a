"""A well-kept library's learner on the same states as ours: the check of the ladder's rung 0.

d3rlpy 2.8's IQL or TD3+BC (its defaults: batch 256, ``StandardObservationScaler``) trains on
a dataset's state vectors (:func:`s2p_gym.offline.adapters.to_d3rlpy` with
``observation="state"``) and is scored by the same evaluation as ``s2p-gym experiment
--observation state``: deterministic actions on the real env's state observations, on the
episode seeds of :func:`s2p_gym.offline.state_policy.evaluation_seed`. d3rlpy pins its own
gymnasium, so this runs in the d3rlpy venv (``.ci/d3rlpy_tests`` makes one):

    python benchmarks/peer_learners.py s2p/reacher-easy-random --algo iql --seed 0 \\
        --out benchmarks/results/table1/peer

One JSON per run, ``<out>/<task>-<kind>_<algo>_seed<k>.json``, written when the run ends
(a finished run is skipped; ``.partial.json`` holds the curve so far while it runs, and a run
cut short starts again): the curve (return and normalised score every ``--eval-every``
updates), the final score, the mean of the evaluations from half way on, and updates/s.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from s2p_gym.data.ids import DatasetId
from s2p_gym.data.loader import load_offline_data
from s2p_gym.io import write_json
from s2p_gym.offline.adapters import to_d3rlpy
from s2p_gym.offline.evaluation import evaluate_state_policy, evaluation_seed


class _Predictor:
    """``act(state)`` of a d3rlpy learner, the interface our evaluation calls."""

    def __init__(self, algo) -> None:
        self.algo = algo

    def act(self, state: np.ndarray) -> np.ndarray:
        return self.algo.predict(np.asarray(state, np.float32)[None])[0]


def _learner(d3rlpy, algo: str):
    scaler = d3rlpy.preprocessing.StandardObservationScaler()
    if algo == "iql":
        return d3rlpy.algos.IQLConfig(observation_scaler=scaler, batch_size=256)
    if algo == "td3bc":
        return d3rlpy.algos.TD3PlusBCConfig(observation_scaler=scaler, batch_size=256)
    raise ValueError(f"--algo is iql or td3bc, got {algo!r}.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "dataset", help="Minari id of the real dataset, e.g. s2p/reacher-easy-random"
    )
    parser.add_argument("--algo", default="iql", choices=("iql", "td3bc"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", default="benchmarks/results/table1/peer")
    args = parser.parse_args()

    import d3rlpy
    import torch

    torch.set_num_threads(1)
    source = DatasetId.from_id_or_folder(args.dataset)
    cell = f"{source.task}-{source.kind}"
    path = Path(args.out) / f"{cell}_{args.algo}_seed{args.seed}.json"
    partial = path.with_suffix(".partial.json")
    if path.is_file():
        print(f"{path} exists: finished earlier")
        return
    d3rlpy.seed(args.seed)
    dataset = to_d3rlpy(load_offline_data(args.dataset), observation="state")
    algo = _learner(d3rlpy, args.algo).create(device="cpu:0")
    curve, update_seconds = [], 0.0
    started = time.perf_counter()
    fitter = algo.fitter(
        dataset,
        n_steps=args.steps,
        n_steps_per_epoch=args.eval_every,
        show_progress=False,
        save_interval=10**9,
        logger_adapter=d3rlpy.logging.NoopAdapterFactory(),
    )
    for epoch, _metrics in fitter:
        update_seconds += time.perf_counter() - started
        result = evaluate_state_policy(
            _Predictor(algo), source.task, args.eval_episodes, evaluation_seed(args.seed)
        )
        step = epoch * args.eval_every
        curve.append({"step": step} | {k: result[k] for k in ("return_mean", "normalized_score")})
        score = result["normalized_score"]
        print(f"{cell} {args.algo} seed {args.seed}: {step} updates, score {score:.1f}", flush=True)
        # The curve so far, after every evaluation: a run cut short still reports.
        write_json(partial, _record(args, d3rlpy.__version__, curve, step / update_seconds))
        started = time.perf_counter()
    write_json(path, _record(args, d3rlpy.__version__, curve, args.steps / update_seconds))
    partial.unlink()
    print(json.dumps({"final": curve[-1]["normalized_score"]}))


def _record(args, version: str, curve: list[dict], updates_per_s: float) -> dict:
    scores = [row["normalized_score"] for row in curve]
    late = [row["normalized_score"] for row in curve if row["step"] >= args.steps // 2]
    return {
        "dataset": args.dataset,
        "observation": "state",
        "library": f"d3rlpy {version}",
        "algo": args.algo,
        "seed": args.seed,
        "config": {"batch_size": 256, "observation_scaler": "standard", "defaults": True},
        "steps": args.steps,
        "finished": curve[-1]["step"] >= args.steps,
        "eval_episodes": args.eval_episodes,
        "curve": curve,
        "final_normalized_score": scores[-1],
        "late_mean": float(np.mean(late)) if late else None,
        "updates_per_s": updates_per_s,
    }


if __name__ == "__main__":
    main()
