"""Batch sampling from memory against from a memory-mapped frames file (``frames_file``).

Loads one built dataset both ways and times 256-transition batches with frame stack 3 (the
same seed, the same batches), plus the process's resident memory after each load.

    python benchmarks/memmap_throughput.py --dataset s2p/reacher-easy-random \
        --frames-file /tmp/reacher.npy --json benchmarks/results/memmap_throughput.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from s2p_gym.data.loader import load_offline_data
from s2p_gym.io import write_json


def resident_mb() -> float:
    """Current resident set size of this process, MB (Linux)."""
    with open("/proc/self/statm") as handle:
        pages = int(handle.read().split()[1])
    import os

    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def batches_per_s(data, batch_size: int, repeats: int) -> float:
    rng = np.random.default_rng(0)
    data.sample(batch_size, rng)
    start = time.perf_counter()
    for _ in range(repeats):
        data.sample(batch_size, rng)
    return repeats / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="s2p/reacher-easy-random")
    parser.add_argument("--frames-file", required=True)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    report = {"dataset": args.dataset, "batch_size": args.batch_size}
    mapped = load_offline_data(args.dataset, frames_file=args.frames_file)
    report["memmap_resident_mb_after_load"] = round(resident_mb(), 1)
    report["memmap_batches_per_s"] = round(batches_per_s(mapped, args.batch_size, args.repeats), 1)
    report["frames_mb"] = round(mapped.frames_chw.nbytes / 1e6, 1)
    del mapped
    in_memory = load_offline_data(args.dataset)
    report["memory_resident_mb_after_load"] = round(resident_mb(), 1)
    report["memory_batches_per_s"] = round(
        batches_per_s(in_memory, args.batch_size, args.repeats), 1
    )
    print(report)
    if args.json:
        write_json(args.json, report)


if __name__ == "__main__":
    main()
