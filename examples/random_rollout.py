"""Roll a random policy through an S2P pixel env and save the frames as a GIF.

python examples/random_rollout.py --env S2P/WalkerWalk-v0 --steps 200 --out walker.gif
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import s2p_gym
from s2p_gym.io import save_gif

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--env", default="S2P/CheetahRun-v0")
parser.add_argument("--steps", type=int, default=100)
parser.add_argument("--image-size", type=int, default=64)
parser.add_argument("--out", default="rollout.gif")
args = parser.parse_args()

gym.register_envs(s2p_gym)
env = gym.make(args.env, image_size=args.image_size)
env.action_space.seed(0)
observation, info = env.reset(seed=0)
frames, episode_return = [observation["pixels"]], 0.0
for _ in range(args.steps):
    observation, reward, terminated, truncated, info = env.step(env.action_space.sample())
    frames.append(observation["pixels"])
    episode_return += reward
    if terminated or truncated:
        break
save_gif(args.out, np.stack(frames), fps=env.unwrapped.metadata["render_fps"], scale=2)
print(f"{args.env}: return {episode_return:.1f} over {len(frames) - 1} steps -> {args.out}")
