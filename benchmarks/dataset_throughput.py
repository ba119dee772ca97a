"""Dataset figures: build time per 10k steps, bytes per stored frame, batch sampling speed.

Builds (or reuses, with ``--reuse``) one dataset, then times 256-transition batches with frame
stack 3 from :class:`s2p_gym.data.loader.OfflineData` against the ceiling of a plain in-memory
numpy array holding the stacks precomputed (3x the memory).

    python benchmarks/dataset_throughput.py --name reacher-easy-random --steps 10000 \
        --workers 2 --json benchmarks/results/dataset_throughput.json
"""

from __future__ import annotations

import argparse
import time

import minari
import numpy as np

from s2p_gym.data.build import BuildConfig, build_dataset, datasets_root, folder_size
from s2p_gym.data.loader import load_offline_data
from s2p_gym.io import write_json


def batches_per_second(sample, repeats: int) -> float:
    sample()
    start = time.perf_counter()
    for _ in range(repeats):
        sample()
    return repeats / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--name", default="reacher-easy-random")
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--reuse", action="store_true", help="time sampling on a built dataset")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    figures: dict = {"name": args.name}
    if not args.reuse:
        card = build_dataset(
            BuildConfig(name=args.name, steps=args.steps, workers=args.workers, force=True)
        )
        figures["build_seconds"] = card["build_seconds"]
        figures["build_seconds_per_10k_steps"] = card["build_seconds"] * 1e4 / card["steps"]
        figures["workers"] = args.workers
    dataset = minari.load_dataset(f"s2p/{args.name}")
    frames = dataset.total_steps + dataset.total_episodes
    figures["steps"] = dataset.total_steps
    figures["bytes_per_frame_on_disk"] = (
        folder_size(datasets_root() / dataset.spec.dataset_id) / frames
    )

    start = time.perf_counter()
    data = load_offline_data(dataset)
    figures["load_seconds"] = time.perf_counter() - start
    figures["raw_pixel_bytes_per_frame"] = int(np.prod(data.frames.shape[1:]))
    figures["loader_memory_over_raw_frames"] = data.frames.nbytes / (
        dataset.total_steps * figures["raw_pixel_bytes_per_frame"]
    )

    rng = np.random.default_rng(0)
    loader_rate = batches_per_second(
        lambda: data.sample(args.batch_size, rng, frame_stack=3), args.repeats
    )
    # The ceiling: obs and next-obs stacks precomputed in memory (6x the frames' bytes),
    # gathered with one fancy index each.
    stacked = data.stack_frames(data.obs_index, 3)
    stacked_next = data.stack_frames(data.next_obs_index, 3)

    def ceiling_sample():
        index = rng.integers(0, len(stacked), args.batch_size)
        return stacked[index], stacked_next[index]

    ceiling_rate = batches_per_second(ceiling_sample, args.repeats)
    figures.update(
        batch_size=args.batch_size,
        loader_batches_per_s=loader_rate,
        loader_frames_per_s=loader_rate * args.batch_size,
        numpy_ceiling_batches_per_s=ceiling_rate,
        loader_over_ceiling=loader_rate / ceiling_rate,
    )
    for key, value in figures.items():
        print(f"{key}: {value:.4g}" if isinstance(value, float) else f"{key}: {value}")
    if args.json:
        write_json(args.json, figures)


if __name__ == "__main__":
    main()
