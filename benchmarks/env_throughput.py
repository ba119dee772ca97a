"""Env steps per second of the real S2P pixel envs (a benchmark, not a test).

For each image size, render quality and process count it times random-action steps that
return pixels (the physics, the action repeat and one render per policy step), and state-only
steps as the physics ceiling. "Processes" > 1 uses Gymnasium's AsyncVectorEnv, one worker
per core. Prints a Markdown table and writes the figures as JSON; also saves a picture
comparing the render qualities (``--picture``).

    python benchmarks/env_throughput.py --json benchmarks/results/env_throughput.json \
        --picture docs/images/render_quality.png
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np

import s2p_gym
from s2p_gym.io import write_json
from s2p_gym.tasks import get_task


def steps_per_second(
    env_id: str, processes: int, steps: int, warmup: int = 10, **env_kwargs
) -> float:
    """Policy steps per second summed over ``processes`` envs."""
    if processes == 1:
        env = gym.make(env_id, **env_kwargs)
    else:
        env = gym.make_vec(env_id, num_envs=processes, vectorization_mode="async", **env_kwargs)
    env.action_space.seed(0)
    env.reset(seed=0)
    for _ in range(warmup):
        env.step(env.action_space.sample())
    start = time.perf_counter()
    for _ in range(steps):
        env.step(env.action_space.sample())
    elapsed = time.perf_counter() - start
    env.close()
    return processes * steps / elapsed


def quality_picture(path: str, tasks: list[str], size: int = 64, scale: int = 3) -> None:
    """Frames of each task after 20 random steps: the suite's look above, "fast" below."""
    from PIL import Image

    rows = []
    for quality in ("suite", "fast"):
        frames = []
        for task in tasks:
            env = gym.make(get_task(task).env_id, image_size=size, render_quality=quality)
            env.action_space.seed(1)
            env.reset(seed=1)
            for _ in range(20):
                observation, *_ = env.step(env.action_space.sample())
            frames.append(observation["pixels"])
            env.close()
        rows.append(np.concatenate(frames, axis=1))
    grid = np.concatenate(rows, axis=0).repeat(scale, 0).repeat(scale, 1)
    Image.fromarray(grid).save(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="cheetah-run,walker-walk")
    parser.add_argument("--sizes", default="64,84,128")
    parser.add_argument("--steps", type=int, default=300, help="timed steps per measurement")
    parser.add_argument("--processes", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--json", default=None, help="write the figures here")
    parser.add_argument("--picture", default=None, help="save the render-quality comparison")
    args = parser.parse_args()
    gym.register_envs(s2p_gym)

    rows = []
    for task in args.tasks.split(","):
        env_id = get_task(task).env_id
        state_rate = steps_per_second(env_id, 1, args.steps * 4, obs_type="state")
        rows.append(
            {
                "task": task,
                "obs": "state",
                "size": "-",
                "quality": "-",
                "processes": 1,
                "steps_per_s": state_rate,
            }
        )
        for size in map(int, args.sizes.split(",")):
            for quality, processes in (("suite", 1), ("fast", 1), ("fast", args.processes)):
                rate = steps_per_second(
                    env_id, processes, args.steps, image_size=size, render_quality=quality
                )
                rows.append(
                    {
                        "task": task,
                        "obs": "pixels+state",
                        "size": size,
                        "quality": quality,
                        "processes": processes,
                        "steps_per_s": rate,
                    }
                )
                print(f"{task} {size}px {quality} x{processes}: {rate:.0f} steps/s", flush=True)

    print("\n| task | obs | size | render quality | processes | steps/s |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['task']} | {row['obs']} | {row['size']} | {row['quality']} | "
            f"{row['processes']} | {row['steps_per_s']:.0f} |"
        )
    if args.json:
        write_json(
            args.json,
            {
                "machine": {
                    "cpus": os.cpu_count(),
                    "platform": platform.platform(),
                    "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
                },
                "rows": rows,
            },
        )
    if args.picture:
        quality_picture(
            args.picture,
            [
                "cheetah-run",
                "walker-walk",
                "reacher-easy",
                "ball-in-cup-catch",
                "cartpole-swingup",
                "finger-spin",
            ],
        )


if __name__ == "__main__":
    main()
