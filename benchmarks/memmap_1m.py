"""Sampling from a 1M-step dataset's frames on disk: resident memory and batches/s.

A V-D4RL-sized dataset at 64 px holds 12.3 GB of frames. Building one here would take hours
of rendering, so its frames are synthesised: ``--episodes`` 1000 of 1000 steps (1,001,000 frames)
written into a ``.npy`` file the way ``load_offline_data(frames_file=...)`` writes one, then
memory-mapped read-only into an :class:`~s2p_gym.data.loader.OfflineData` whose frame
stacks, episode starts and transitions are those of a real dataset of that shape. Sampling
touches only the pages of the frames its batches read.

    python benchmarks/memmap_1m.py --frames-file /tmp/frames_1m.npy \
        --json benchmarks/results/memmap_1m.json
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from s2p_gym.data.loader import OfflineData
from s2p_gym.io import write_json

STEPS, SIZE = 1000, 64


def resident_mb() -> dict[str, float]:
    """This process's resident memory, MB (Linux): ``anonymous`` (its own allocations, what
    it costs the machine) and ``file`` (pages of the mapped frames in the page cache, which
    the kernel reclaims under memory pressure and counts in the RSS)."""
    fields = {}
    with open("/proc/self/status") as handle:
        for line in handle:
            name, _, value = line.partition(":")
            if name in ("RssAnon", "RssFile"):
                fields[name] = int(value.split()[0]) / 1e3  # kB -> MB
    return {"anonymous": round(fields["RssAnon"], 1), "file": round(fields["RssFile"], 1)}


def write_frames(path: Path, episodes: int) -> float:
    """Writes the synthetic frames (each frame's pixels derived from its index); seconds."""
    start = time.perf_counter()
    shape = (episodes * (STEPS + 1), 3, SIZE, SIZE)
    frames = np.lib.format.open_memmap(path, "w+", np.uint8, shape)
    pattern = np.arange(3 * SIZE * SIZE, dtype=np.uint32).reshape(3, SIZE, SIZE)
    for episode in range(episodes):
        first = episode * (STEPS + 1)
        index = np.arange(first, first + STEPS + 1, dtype=np.uint32)[:, None, None, None]
        frames[first : first + STEPS + 1] = ((pattern + index) % 251).astype(np.uint8)
    frames.flush()
    del frames
    return time.perf_counter() - start


def offline_data(frames: np.ndarray, episodes: int) -> OfflineData:
    """The transitions of ``episodes`` episodes of STEPS steps over ``frames``."""
    frame_count = episodes * (STEPS + 1)
    starts = np.repeat(np.arange(episodes) * (STEPS + 1), STEPS + 1)
    obs_index = (np.arange(episodes)[:, None] * (STEPS + 1) + np.arange(STEPS)[None]).ravel()
    transitions = episodes * STEPS
    timeouts = np.zeros(transitions, bool)
    timeouts[STEPS - 1 :: STEPS] = True
    return OfflineData(
        frames_chw=frames,
        states=np.zeros((frame_count, 1), np.float32),
        episode_start=starts.astype(np.int64),
        obs_index=obs_index.astype(np.int64),
        actions=np.zeros((transitions, 1), np.float32),
        rewards=np.zeros(transitions, np.float32),
        terminals=np.zeros(transitions, bool),
        timeouts=timeouts,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames-file", required=True)
    parser.add_argument("--episodes", type=int, default=1000, help="of 1000 steps each")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=1000)
    parser.add_argument("--keep", action="store_true", help="keep the 12 GB file afterwards")
    parser.add_argument(
        "--cold",
        action="store_true",
        help="drop the page cache after writing (root), so batches read the disk as a dataset "
        "larger than RAM would",
    )
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    path = Path(args.frames_file)
    report: dict = {"episodes": args.episodes, "steps": args.episodes * STEPS, "image_size": SIZE}
    report["write_seconds"] = round(write_frames(path, args.episodes), 1)
    report["page_cache"] = "warm (just written)"
    if args.cold:
        os.sync()
        Path("/proc/sys/vm/drop_caches").write_text("1\n")
        report["page_cache"] = "cold (dropped after writing)"
    frames = np.load(path, mmap_mode="r")
    report["frames_gb"] = round(frames.nbytes / 1e9, 2)
    data = offline_data(frames, args.episodes)
    report["resident_mb_before_sampling"] = resident_mb()
    rng = np.random.default_rng(0)
    batch = data.sample(args.batch_size, rng, 3)
    assert batch["pixels"].shape == (args.batch_size, 9, SIZE, SIZE), batch["pixels"].shape
    start = time.perf_counter()
    for _ in range(args.repeats):
        data.sample(args.batch_size, rng, 3)
    report["batches_per_s"] = round(args.repeats / (time.perf_counter() - start), 1)
    report["batches"] = args.repeats + 1
    report["batch_size"] = args.batch_size
    report["resident_mb_after_sampling"] = resident_mb()
    print(report)
    if args.json:
        write_json(args.json, report)
    if not args.keep:
        del frames, data
        path.unlink()


if __name__ == "__main__":
    main()
