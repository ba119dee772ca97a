"""Train IQL on the pixels of an s2p dataset, optionally mixed with S2P synthetic data.

A single readable loop in the spirit of CleanRL, built from the pieces of ``s2p_gym.offline``
(:func:`s2p_gym.offline.train.train` and the experiment runner add logging, plots and
resumable checkpoints around the same loop).

    s2p-gym datasets build reacher-easy-random
    python examples/train_offline.py --dataset s2p/reacher-easy-random --steps 20000
    # real + synthetic, half of each batch from each (the paper's f = 0.5):
    python examples/train_offline.py --dataset s2p/reacher-easy-random \
        --synthetic s2p/reacher-easy-random-s2p --ratio 0.5
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import s2p_gym  # noqa: F401  (registers the envs, resolves version-less dataset ids)
from s2p_gym.data.loader import load_offline_data
from s2p_gym.devices import resolve_device
from s2p_gym.offline.algorithms import IQL, IQLConfig
from s2p_gym.offline.evaluation import evaluate_policy
from s2p_gym.offline.experiment import parse_dataset

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--dataset", default="s2p/reacher-easy-random", help="real dataset id")
parser.add_argument("--synthetic", default="", help="S2P dataset id to mix in (optional)")
parser.add_argument("--ratio", type=float, default=0.5, help="share of real transitions")
parser.add_argument("--steps", type=int, default=20_000, help="gradient steps")
parser.add_argument("--batch-size", type=int, default=128)
parser.add_argument("--hidden", type=int, default=256, help="MLP width (paper: 1024)")
parser.add_argument("--frame-stack", type=int, default=3)
parser.add_argument("--eval-every", type=int, default=5_000)
parser.add_argument("--eval-episodes", type=int, default=5)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--device", default="auto", help="auto: CUDA when available")
parser.add_argument("--out", default="runs/examples/iql", help="where the policy is saved")
args = parser.parse_args()

# 1. Data: the real transitions, and a sampler that mixes in synthetic ones if asked to.
task, _ = parse_dataset(args.dataset)
real = load_offline_data(args.dataset)
if args.synthetic:
    from s2p_gym.data.mixing import MixedSampler

    source = MixedSampler(real, load_offline_data(args.synthetic), args.ratio)
else:
    source = real
image_size = real.frames_chw.shape[-1]
print(f"{task}: {len(real)} real transitions, {image_size} px frames")

# 2. Learner: pixel encoder trained by the critics; IQL's expectile value and AWR actor.
rng = np.random.default_rng(args.seed)
torch.manual_seed(args.seed)
device = resolve_device(args.device)
agent = IQL(
    obs_shape=(3 * args.frame_stack, image_size, image_size),
    action_dim=real.actions.shape[1],
    config=IQLConfig(hidden=args.hidden, expectile=0.7, temperature=3.0),
    device=device,
    seed=args.seed,
)

# 3. The loop: sample, update, now and then evaluate on the real environment.
start = time.perf_counter()
for step in range(1, args.steps + 1):
    batch = source.sample(args.batch_size, rng, args.frame_stack)
    losses = agent.update(batch)
    if step % 500 == 0:
        rate = step / (time.perf_counter() - start)
        print(f"step {step}: " + ", ".join(f"{k} {v:.3g}" for k, v in losses.items()), end="")
        print(f" ({rate:.1f} steps/s on {device})")
    if step % args.eval_every == 0 or step == args.steps:
        result = evaluate_policy(
            agent,
            task,
            episodes=args.eval_episodes,
            seed=1_000_000,
            frame_stack=args.frame_stack,
            image_size=image_size,
        )
        print(
            f"step {step}: return {result['return_mean']:.1f} +- {result['return_std']:.1f}, "
            f"normalised score {result['normalized_score']:.1f}"
        )

path = agent.save(args.out, "policy", {"task": task, "step": args.steps})
print(f"saved {path} (reload: s2p_gym.offline.load_algorithm({args.out!r}))")
