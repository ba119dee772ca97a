"""Would stacking a Table 1 cell's runs into one batched network pay on a CPU?

A cell trains 12 independent IQL runs (4 variants x 3 seeds) on latent features. Held as one
network whose weights carry a leading member axis (``baddbmm`` in place of ``Linear``), the
12 runs would be one update per step: Adam is elementwise, so one Adam over the stacked
weights is 12 independent Adams, and the summed losses give each member its own gradient.
This times an IQL-shaped update (value expectile, advantage-weighted actor, twin critics,
Polyak targets: the losses of ``IQLConfig``) for E stacked members against the package's own
IQL (``benchmarks/latent_learner_throughput.py``) at the latent protocol's sizes, alternating
so that all rates share the machine's state.

python benchmarks/stacked_learners.py --json benchmarks/results/stacked_learners.json
"""

from __future__ import annotations

import argparse
import json
import math

import torch
from latent_learner_throughput import calls_per_s, updates_per_s
from torch import nn

from s2p_gym.devices import cpu_description

ACTION_DIM = 6  # as latent_learner_throughput.py


class StackedLinear(nn.Module):
    """``members`` independent ``Linear(inputs, outputs)`` layers applied as one batched matmul."""

    def __init__(self, members: int, inputs: int, outputs: int) -> None:
        super().__init__()
        bound = 1 / math.sqrt(inputs)
        self.weight = nn.Parameter(torch.empty(members, inputs, outputs).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, outputs).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


def stacked_mlp(members: int, inputs: int, outputs: int, hidden: int) -> nn.Sequential:
    layers = [StackedLinear(members, inputs, hidden), nn.ReLU()]
    layers += [StackedLinear(members, hidden, hidden), nn.ReLU()]
    return nn.Sequential(*layers, StackedLinear(members, hidden, outputs))


class StackedIQL:
    """IQL's networks for ``members`` runs at once; :meth:`update` is one step of all."""

    def __init__(self, members: int, latent: int, hidden: int) -> None:
        def critic() -> nn.Sequential:
            return stacked_mlp(members, latent + ACTION_DIM, 1, hidden)

        self.critics, self.targets = [critic(), critic()], [critic(), critic()]
        for target, source in zip(self.targets, self.critics, strict=True):
            target.load_state_dict(source.state_dict())
        self.value = stacked_mlp(members, latent, 1, hidden)
        self.actor = stacked_mlp(members, latent, 2 * ACTION_DIM, hidden)
        critic_parameters = [p for critic in self.critics for p in critic.parameters()]
        self.optimizers = [
            torch.optim.Adam(critic_parameters, 3e-4),
            torch.optim.Adam(self.value.parameters(), 3e-4),
            torch.optim.Adam(self.actor.parameters(), 1e-4),
        ]

    def update(self, latent, action, reward, next_latent) -> None:
        """Each loss is a sum over members of that member's mean, so gradients stay per run."""
        members = latent.shape[0]
        pair = torch.cat([latent, action], -1)
        with torch.no_grad():
            target = reward + 0.99 * self.value(next_latent).squeeze(-1)
            target_q = torch.min(*(head(pair) for head in self.targets)).squeeze(-1)
        value = self.value(latent).squeeze(-1)
        difference = target_q - value
        value_loss = (torch.abs(0.7 - (difference < 0).float()) * difference.square()).mean()
        weight = torch.exp((3.0 * difference.detach()).clamp(max=math.log(100.0)))
        mean, log_std = self.actor(latent).chunk(2, -1)
        std = log_std.clamp(-5.0, 2.0).exp()
        log_prob = torch.distributions.Normal(torch.tanh(mean), std).log_prob(action).sum(-1)
        actor_loss = -(weight * log_prob).mean()
        critic_loss = sum(
            (critic(pair).squeeze(-1) - target).square().mean() for critic in self.critics
        )
        for optimizer in self.optimizers:
            optimizer.zero_grad(set_to_none=True)
        (members * (value_loss + actor_loss + critic_loss)).backward()
        for optimizer in self.optimizers:
            optimizer.step()
        with torch.no_grad():
            for target, source in zip(self.targets, self.critics, strict=True):
                for target_weight, weight_ in zip(
                    target.parameters(), source.parameters(), strict=True
                ):
                    target_weight.lerp_(weight_, 0.005)


def stacked_steps_per_s(members: int, latent: int, hidden: int, batch: int, seconds: float):
    torch.manual_seed(0)
    learner = StackedIQL(members, latent, hidden)
    shape = (members, batch)
    data = (
        torch.randn(*shape, latent),
        torch.rand(*shape, ACTION_DIM) * 2 - 1,
        torch.randn(*shape),
        torch.randn(*shape, latent),
    )
    return calls_per_s(lambda: learner.update(*data), seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latent", type=int, default=288)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--members", type=int, nargs="+", default=[1, 3, 12])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rounds = []
    for _ in range(args.repeats):
        sizes = (args.hidden, args.latent, args.batch, args.seconds)
        row = {"package_iql": updates_per_s("iql", *sizes)}
        for members in args.members:
            steps = stacked_steps_per_s(members, args.latent, args.hidden, args.batch, args.seconds)
            row[f"stacked_{members}"] = {"steps_per_s": steps, "run_updates_per_s": members * steps}
        rounds.append(row)
        summary = ", ".join(
            f"{members} stacked {row[f'stacked_{members}']['run_updates_per_s']:.0f}"
            for members in args.members
        )
        print(f"run-updates/s: package IQL {row['package_iql']:.0f}, {summary}", flush=True)
    if args.json:
        settings = {k: getattr(args, k) for k in ("latent", "hidden", "batch", "seconds")}
        report = {"cpu": cpu_description(), **settings, "rounds": rounds}
        with open(args.json, "w") as handle:
            json.dump(report, handle, indent=2)


if __name__ == "__main__":
    main()
