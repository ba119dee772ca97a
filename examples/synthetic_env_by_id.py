"""Real beside imagined: a zoo task's synthetic env by id, stepped with the real env's actions.

Both envs start from the same real reset (the synthetic env's ``start_frame`` ``i`` is the real
env reset with seed ``i``); the shipped expert policy acts on the real env's states and the
synthetic env takes the same actions, open loop. The GIF shows real | imagined | error.

python examples/synthetic_env_by_id.py --task cheetah-run --steps 100 --out real_vs_imagined.gif
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import s2p_gym
from s2p_gym.data.behaviour import actor_policy, policy_folder
from s2p_gym.evaluation.metrics import psnr
from s2p_gym.io import save_gif, save_strip
from s2p_gym.tasks import get_task

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--task", default="cheetah-run")
parser.add_argument("--steps", type=int, default=100)
parser.add_argument("--start", type=int, default=0, help="Real reset seed = start frame.")
parser.add_argument("--out", default="real_vs_imagined.gif")
args = parser.parse_args()

gym.register_envs(s2p_gym)
spec = get_task(args.task)
started = time.perf_counter()
imagined_env = gym.make(spec.synthetic_env_id)  # the zoo's models, starts from real resets
made = time.perf_counter() - started
size = imagined_env.observation_space["pixels"].shape[0]
real_env = gym.make(spec.env_id, image_size=size)
policy = actor_policy(policy_folder(args.task) / "expert")
rng = np.random.default_rng(0)

real, _ = real_env.reset(seed=args.start)
imagined, _ = imagined_env.reset(seed=0, options={"start_frame": args.start})
np.testing.assert_array_equal(real["pixels"], imagined["pixels"])  # the same start
frames = [np.concatenate([real["pixels"], imagined["pixels"], 0 * real["pixels"]], axis=1)]
for _ in range(args.steps):
    action = policy(real["state"], rng)
    real, *_ = real_env.step(action)
    imagined, *_ = imagined_env.step(action)
    error = np.abs(real["pixels"].astype(np.int16) - imagined["pixels"]).astype(np.uint8)
    frames.append(np.concatenate([real["pixels"], imagined["pixels"], error], axis=1))
frames = np.stack(frames)
save_gif(args.out, frames, fps=real_env.unwrapped.metadata["render_fps"], scale=2)
save_strip(args.out.rsplit(".", 1)[0] + ".png", frames, max_frames=6)
real_frames, imagined_frames = frames[1:, :, :size], frames[1:, :, size : 2 * size]
print(
    f"{spec.synthetic_env_id}: made in {made:.1f} s; {args.steps} open-loop steps, PSNR "
    f"{psnr(imagined_frames, real_frames).mean():.2f} dB against the real frames -> {args.out}"
)
