"""Updates per second of the offline learners on latent features (the paper's protocol).

Random 288-d latents (the paper's latent size) and actions, batch 128, one torch thread: what
a learner costs once the frames are encoded. Widths: 256 (the CPU default) and 1024 (the
paper's Q and pi MLPs).

python benchmarks/latent_learner_throughput.py \
    --json benchmarks/results/latent_learner_throughput.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from s2p_gym.offline.algorithms import BCConfig, CQLConfig, IQLConfig, make_algorithm

CONFIGS = {"bc": BCConfig, "iql": IQLConfig, "cql": CQLConfig}


def updates_per_s(algo: str, hidden: int, latent: int, batch: int, seconds: float) -> float:
    torch.manual_seed(0)
    learner = make_algorithm(algo, (latent,), 6, CONFIGS[algo](hidden=hidden))
    rng = np.random.default_rng(0)
    data = {
        "latent": rng.normal(size=(batch, latent)).astype(np.float32),
        "next_latent": rng.normal(size=(batch, latent)).astype(np.float32),
        "action": rng.uniform(-1, 1, (batch, 6)).astype(np.float32),
        "reward": rng.normal(size=batch).astype(np.float32),
        "terminal": np.zeros(batch, bool),
    }
    return calls_per_s(lambda: learner.update(data), seconds)


def calls_per_s(step, seconds: float) -> float:
    """How often ``step()`` runs per second over ``seconds``, after one warm-up call."""
    step()
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        count += 1
    return count / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latent", type=int, default=288)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {}
    for algo in ("bc", "iql", "cql"):
        for hidden in (256, 1024):
            rate = updates_per_s(algo, hidden, args.latent, args.batch, args.seconds)
            results[f"{algo}_hidden{hidden}"] = round(rate, 1)
            print(f"{algo} hidden {hidden}: {rate:.1f} updates/s")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"latent": args.latent, "batch": args.batch, **results}, handle, indent=2)


if __name__ == "__main__":
    main()
