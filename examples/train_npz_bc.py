"""A CORL-style single-file learner on an exported ``.npz``: behaviour cloning on pixel stacks.

    python examples/export_npz.py --dataset s2p/reacher-easy-random --out reacher.npz
    python examples/train_npz_bc.py --npz reacher.npz --steps 1000

It reads the file as CORL's scripts read D4RL (``observations``, ``actions``, ``rewards``,
``next_observations``, ``terminals``: :func:`s2p_gym.offline.adapters.d4rl_arrays`), keeps the
``synthetic`` flag to report the share of imagined transitions, and uses nothing of s2p-gym
beyond that: swap the loss for TD3+BC or IQL as in any CORL script.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torch import nn

from s2p_gym.offline.adapters import d4rl_arrays, load_npz

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--npz", required=True, help="a file of examples/export_npz.py or to_npz")
parser.add_argument("--steps", type=int, default=1000)
parser.add_argument("--batch-size", type=int, default=64)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--device", default="cpu")
args = parser.parse_args()

data = d4rl_arrays(load_npz(args.npz))
observations = torch.from_numpy(data["observations"])  # (N, 3k, H, W) uint8
actions = torch.from_numpy(data["actions"])
synthetic = data.get("synthetic", np.zeros(len(actions), bool))
shape = tuple(observations.shape[1:])
print(f"{len(actions)} transitions, {synthetic.mean():.1%} imagined, observations {shape}")

torch.manual_seed(args.seed)
channels, size = observations.shape[1], observations.shape[-1]
policy = nn.Sequential(
    nn.Conv2d(channels, 32, 3, stride=2),
    nn.ReLU(),
    nn.Conv2d(32, 32, 3, stride=2),
    nn.ReLU(),
    nn.Flatten(),
    nn.LazyLinear(256),
    nn.ReLU(),
    nn.Linear(256, actions.shape[1]),
    nn.Tanh(),
).to(args.device)
policy(torch.zeros(1, channels, size, size, device=args.device))  # sizes the lazy layer
optimizer = torch.optim.Adam(policy.parameters(), lr=3e-4)
generator = torch.Generator().manual_seed(args.seed)
for step in range(1, args.steps + 1):
    index = torch.randint(0, len(actions), (args.batch_size,), generator=generator)
    stack = observations[index].to(args.device).float().div_(255.0)
    loss = ((policy(stack) - actions[index].to(args.device)) ** 2).mean()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    if step == 1 or step % max(1, args.steps // 5) == 0:
        print(f"step {step:>6}  bc_loss {loss.item():.4f}")
