"""The main job, ``s2p-gym demo``: for now, roll a real S2P pixel env and show its frames.

Writes ``DIR/rollout.gif`` (the episode), ``DIR/strip.png`` (eight frames side by side) and
``DIR/report.json`` (task, steps, return, steps per second).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from s2p_gym.io import save_gif, save_strip, write_json
from s2p_gym.tasks import get_task


@dataclass
class DemoConfig:
    """Arguments of ``s2p-gym demo``."""

    out: str = "runs/demo"
    """Folder the GIF, the PNG strip and ``report.json`` are written to."""
    task: str = "reacher-easy"
    """Task of the table to roll out."""
    steps: int = 100
    """Policy steps to roll (uniform random actions)."""
    image_size: int = 64
    """Side of the rendered frames."""
    seed: int = 0
    """Seed of the reset and of the random policy."""


def run_demo(config: DemoConfig) -> dict:
    """Rolls ``config.steps`` random steps and writes the pictures and the report."""
    import s2p_gym  # noqa: F401  (registers the ids)

    if config.steps < 1:
        raise ValueError(f"steps must be >= 1, got {config.steps}.")
    spec = get_task(config.task)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    env = gym.make(spec.env_id, image_size=config.image_size)
    env.action_space.seed(config.seed)
    observation, _ = env.reset(seed=config.seed)
    frames = [observation["pixels"]]
    episode_return = 0.0
    start = time.perf_counter()
    for _ in tqdm(range(config.steps), desc=f"{spec.env_id} rollout", unit="step"):
        observation, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        frames.append(observation["pixels"])
        episode_return += reward
        if terminated or truncated:
            observation, _ = env.reset()
    elapsed = time.perf_counter() - start
    fps = env.unwrapped.metadata["render_fps"]
    env.close()

    frames_array = np.stack(frames)
    save_gif(out / "rollout.gif", frames_array, fps=fps, scale=2)
    save_strip(out / "strip.png", frames_array)
    report = {
        "config": asdict(config),
        "env_id": spec.env_id,
        "return": episode_return,
        "real_steps_per_s": config.steps / elapsed,
        "files": ["rollout.gif", "strip.png"],
    }
    write_json(out / "report.json", report)
    return report
