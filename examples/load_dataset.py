"""Load an s2p Minari dataset and sample frame-stacked batches for an offline learner.

s2p-gym datasets build reacher-easy-random --steps 2000
python examples/load_dataset.py --dataset s2p/reacher-easy-random
"""

from __future__ import annotations

import argparse

import minari
import numpy as np

from s2p_gym.data.loader import load_offline_data

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--dataset", default="s2p/reacher-easy-random")
parser.add_argument("--batch-size", type=int, default=256)
args = parser.parse_args()

dataset = minari.load_dataset(args.dataset)  # the plain Minari view
print(dataset.spec.dataset_id, dataset.total_episodes, "episodes", dataset.total_steps, "steps")
returns = np.array([episode.rewards.sum() for episode in dataset.iterate_episodes()])
scores = 100 * minari.get_normalized_score(dataset, returns)
print(f"return {returns.mean():.1f}, normalised score {scores.mean():.1f}")

data = load_offline_data(dataset)  # transition arrays, every frame stored once
batch = data.sample(args.batch_size, np.random.default_rng(0), frame_stack=3)
for key, value in batch.items():
    print(f"{key:>12}: {value.dtype} {value.shape}")
