"""Imagined vs real pixel transitions per second on this machine (a benchmark, not a test).

Real: ``S2P/<Task>-v0`` at 64 px, software rendering (Mesa EGL), ``render_quality`` fast
(the default) and suite, random actions, one process. Synthetic: ``SyntheticEnv`` (one env)
and ``SyntheticVectorEnv`` with 64 and 256 envs, for each generator mode of
:mod:`s2p_gym.models.inference` (fp32 eager, fp32 compiled, bf16, bf16 compiled). Speed does
not depend on the weights, so untrained models of the CPU-default generator config and the
paper-size ensemble stand in when no checkpoints are given; the start frames are a small
freshly collected set of real frames.

    python benchmarks/synthetic_throughput.py --threads 1 \
        --json benchmarks/results/synthetic_throughput.json
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

import s2p_gym  # noqa: F401
from s2p_gym.data.loader import OfflineData
from s2p_gym.envs.synthetic_env import Imagination, SyntheticEnv, SyntheticVectorEnv
from s2p_gym.io import write_json
from s2p_gym.models.dynamics import DynamicsEnsemble, EnsembleConfig
from s2p_gym.models.generator import GeneratorConfig, S2PGenerator
from s2p_gym.tasks import get_task

CPU_DEFAULT = dict(w_dim=128, base_channels=16, max_channels=128, mat_hidden=32)
MODES = {
    "fp32": dict(precision="fp32", compile=False),
    "fp32+compile": dict(precision="fp32", compile=True),
    "bf16": dict(precision="bf16", compile=False),
    "bf16+compile": dict(precision="bf16", compile=True),
}


def real_rate(env_id: str, size: int, quality: str, steps: int) -> tuple[float, OfflineData]:
    """Steps/s of the real env, and its frames as a start dataset."""
    env = gym.make(env_id, image_size=size, render_quality=quality)
    observation, _ = env.reset(seed=0)
    env.action_space.seed(0)
    frames, states, actions = [observation["pixels"]], [observation["state"]], []
    start = time.perf_counter()
    for _ in range(steps):
        action = env.action_space.sample()
        observation, _, terminated, truncated, _ = env.step(action)
        frames.append(observation["pixels"])
        states.append(observation["state"])
        actions.append(action)
        if terminated or truncated:
            break
    rate = len(actions) / (time.perf_counter() - start)
    env.close()
    count = len(actions)
    data = OfflineData(
        frames_chw=np.stack(frames).transpose(0, 3, 1, 2).copy(),
        states=np.stack(states).astype(np.float32),
        episode_start=np.zeros(count + 1, np.int64),
        obs_index=np.arange(count),
        actions=np.stack(actions).astype(np.float32),
        rewards=np.zeros(count, np.float32),
        terminals=np.zeros(count, bool),
        timeouts=np.zeros(count, bool),
    )
    return rate, data


def synthetic_rates(imagination: Imagination, steps: int, vector_sizes: list[int]) -> dict:
    """Imagined steps/s: one env, then vector envs of each size."""
    env = SyntheticEnv(imagination=imagination, horizon=10**9)
    env.reset(seed=0)
    env.action_space.seed(0)
    env.step(env.action_space.sample())  # warm-up (and compilation)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(env.action_space.sample())
    rates = {"single": steps / (time.perf_counter() - start)}
    for size in vector_sizes:
        vector = SyntheticVectorEnv(size, imagination=imagination, horizon=10**9)
        vector.reset(seed=0)
        vector.action_space.seed(0)
        vector.step(vector.action_space.sample())
        iterations = max(3, steps // size)
        start = time.perf_counter()
        for _ in range(iterations):
            vector.step(vector.action_space.sample())
        rates[f"vector_{size}"] = iterations * size / (time.perf_counter() - start)
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="cheetah-run")
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--vector-sizes", default="64,256")
    parser.add_argument("--modes", default=",".join(MODES))
    parser.add_argument("--generator", default="", help="checkpoint folder (default: untrained)")
    parser.add_argument("--dynamics", default="", help="checkpoint folder (default: untrained)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default="")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    spec = get_task(args.task)
    results: dict = {"task": spec.name, "image_size": args.size, "threads": args.threads}
    results["real_steps_per_s"] = {}
    for quality in ("fast", "suite"):
        rate, data = real_rate(spec.env_id, args.size, quality, args.steps)
        results["real_steps_per_s"][quality] = rate
        print(f"real {quality}: {rate:.0f} steps/s")
    action_dim = data.actions.shape[1]
    results["synthetic_steps_per_s"] = {}
    for mode in args.modes.split(","):
        torch.manual_seed(0)
        generator = (
            S2PGenerator.load(args.generator)
            if args.generator
            else S2PGenerator(
                GeneratorConfig(state_dim=spec.state_dim, image_size=args.size, **CPU_DEFAULT)
            ).eval()
        )
        dynamics = (
            DynamicsEnsemble.load(args.dynamics)
            if args.dynamics
            else DynamicsEnsemble(EnsembleConfig(spec.state_dim, action_dim)).eval()
        )
        imagination = Imagination(dynamics, generator, data, task=spec.name, **MODES[mode])
        sizes = [int(s) for s in args.vector_sizes.split(",") if s]
        rates = synthetic_rates(imagination, args.steps, sizes)
        results["synthetic_steps_per_s"][mode] = rates
        best = max(rates.values())
        print(
            f"synthetic {mode}: "
            + ", ".join(f"{k} {v:.0f}" for k, v in rates.items())
            + f" steps/s; best / real fast {best / results['real_steps_per_s']['fast']:.2f}x, "
            f"/ real suite {best / results['real_steps_per_s']['suite']:.2f}x"
        )
    if args.json:
        write_json(args.json, results)


if __name__ == "__main__":
    main()
