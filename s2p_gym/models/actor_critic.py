"""The state networks that the behaviour SAC (:mod:`s2p_gym.policies.sac`) and the offline
learners (:mod:`s2p_gym.offline.algorithms`) share: the tanh-squashed Gaussian actor, the twin
critic, and the actor's files (what the dataset builders load as behaviour policies).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from s2p_gym.checkpoint import load_tensors, save_tensors

__all__ = [
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "Actor",
    "TwinCritic",
    "adam",
    "load_actor",
    "mlp",
    "polyak_update",
    "save_actor",
]

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # the usual SAC bounds on the policy's log-std


def adam(parameters, lr: float) -> torch.optim.Adam:
    """Adam on torch's multi-tensor path: one kernel per formula over all parameters instead of
    one per parameter, the same arithmetic (torch takes it by default on CUDA only)."""
    return torch.optim.Adam(parameters, lr=lr, foreach=True)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """``target <- (1 - tau) target + tau source``, every parameter in one multi-tensor call."""
    torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


def mlp(in_size: int, out_size: int, hidden_size: int) -> nn.Sequential:
    """Two hidden ReLU layers."""
    return nn.Sequential(
        nn.Linear(in_size, hidden_size),
        nn.ReLU(),
        nn.Linear(hidden_size, hidden_size),
        nn.ReLU(),
        nn.Linear(hidden_size, out_size),
    )


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy over actions in ``[-1, 1]``."""

    def __init__(self, state_dim: int, action_dim: int, hidden_size: int = 256) -> None:
        super().__init__()
        self.state_dim, self.action_dim, self.hidden_size = state_dim, action_dim, hidden_size
        self.net = mlp(state_dim, 2 * action_dim, hidden_size)

    def forward(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(state).chunk(2, dim=-1)
        # Squash log-std smoothly into its bounds (keeps gradients, unlike a hard clamp).
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1)
        return mean, log_std

    def sample(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action and its log-probability under the squashed Gaussian."""
        mean, log_std = self(state)
        normal = torch.distributions.Normal(mean, log_std.exp())
        pre_tanh = normal.rsample()
        action = torch.tanh(pre_tanh)
        # log pi(a) = log N(u) - sum log(1 - tanh(u)^2), written in the stable softplus form.
        correction = 2 * (math.log(2) - pre_tanh - F.softplus(-2 * pre_tanh))
        log_prob = (normal.log_prob(pre_tanh) - correction).sum(-1)
        return action, log_prob

    @torch.no_grad()
    def act(self, state: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """One action for a numpy state (float32 in, float32 out)."""
        tensor = torch.as_tensor(state, dtype=torch.float32).unsqueeze(0)
        action = torch.tanh(self(tensor)[0]) if deterministic else self.sample(tensor)[0]
        return action.squeeze(0).numpy()

    def config(self) -> dict:
        """Constructor arguments, stored beside the weights."""
        return {
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "hidden_size": self.hidden_size,
        }


class TwinCritic(nn.Module):
    """Two Q-functions; the minimum fights over-estimation."""

    def __init__(self, state_dim: int, action_dim: int, hidden_size: int = 256) -> None:
        super().__init__()
        self.q1 = mlp(state_dim + action_dim, 1, hidden_size)
        self.q2 = mlp(state_dim + action_dim, 1, hidden_size)

    def forward(self, state: torch.Tensor, action: torch.Tensor):
        joint = torch.cat([state, action], dim=-1)
        return self.q1(joint).squeeze(-1), self.q2(joint).squeeze(-1)

    def per_state(self, state: torch.Tensor, actions: torch.Tensor):
        """Both Q-values of ``K`` actions per state: ``state (B, S)``, ``actions (B, K, A)`` ->
        two ``(B, K)``, equal to :meth:`forward` on each state repeated ``K`` times. The
        state's share of the first layer is computed once per state, not once per action:
        CQL's penalty queries 30 actions per state."""
        values = []
        for q in (self.q1, self.q2):
            first = q[0]
            state_part = F.linear(state, first.weight[:, : state.shape[-1]], first.bias)
            action_part = F.linear(actions, first.weight[:, state.shape[-1] :])
            values.append(q[1:](state_part.unsqueeze(1) + action_part).squeeze(-1))
        return values[0], values[1]


def save_actor(actor: Actor, path_stem: Path, extra: dict | None = None) -> None:
    """Writes an actor as ``<stem>.safetensors`` + ``<stem>.json``."""
    save_tensors(
        path_stem.parent, path_stem.name, actor.state_dict(), {**actor.config(), **(extra or {})}
    )


def load_actor(path_stem: str | Path) -> tuple[Actor, dict]:
    """Reads an actor written by :func:`save_actor` (``path/expert`` for ``expert.*``)."""
    path_stem = Path(path_stem)
    tensors, config = load_tensors(path_stem.parent, path_stem.name)
    actor = Actor(config["state_dim"], config["action_dim"], config["hidden_size"])
    # Shipped copies are float16 (half the bytes in git); compute in float32 regardless.
    actor.load_state_dict({key: value.float() for key, value in tensors.items()})
    actor.eval()
    return actor, config
