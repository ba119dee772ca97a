"""The probabilistic dynamics ensemble of S2P (paper section 3.2; MOPO/PETS-style model).

``N`` members, each an MLP of ``layers`` Swish hidden layers, map a standardised
``[state, action]`` to a diagonal Gaussian over the standardised target
``[s' - s, r]``: the next-state mean is a residual on the input state. Log-stds are
soft-clamped between learnable bounds (``max_logstd``/``min_logstd``, initialised at 1 and -5)
as in PETS and MOPO.

The members are vectorised: each layer's weights are one ``(N, in, out)`` parameter and a
layer is one :func:`torch.baddbmm` over all members, so the ensemble costs one matrix product
per layer whatever ``N`` is.

:meth:`DynamicsEnsemble.predict` is the inner loop of the synthetic env: numpy or torch in,
the same type out; one member drawn uniformly per sample (among the elites), its mean
(``deterministic``) or a sample of its Gaussian, and three uncertainty estimates computed, as
the authors do, in the normalised target space over all ``ns + 1`` outputs:

- ``max_var``: ``max_i ||sigma_i||_2`` (MOPO's max aleatoric std);
- ``ens_var``: ``max_i ||mu_i - mean_j mu_j||_2`` (ensemble disagreement);
- ``average``: the mean of the two.

The uncertainty is always taken over all members, elites or not (MOPO does the same).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tyro.conf import Suppress

from s2p_gym.checkpoint import config_from_dict, load_tensors, save_tensors
from s2p_gym.models.encoding import constant_safe_std

__all__ = [
    "DYNAMICS_FORMAT",
    "UNCERTAINTY_TYPES",
    "DynamicsEnsemble",
    "DynamicsPrediction",
    "EnsembleConfig",
    "gaussian_nll",
    "penalized_reward",
    "uncertainties",
]

DYNAMICS_FORMAT = "s2p-dynamics-v1"
UNCERTAINTY_TYPES = ("max_var", "ens_var", "average")
_CHECKPOINT_NAME = "dynamics"
_ACTIVATIONS = {"swish": F.silu, "relu": F.relu}
_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def _mopo_weight_decay(layers: int) -> tuple[float, ...]:
    """MOPO's per-layer decay (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, ..., 1e-4 for the output)."""
    return tuple((2.5e-5, 5e-5, 7.5e-5)[min(i, 2)] for i in range(layers)) + (1e-4,)


@dataclass
class EnsembleConfig:
    """Hyper-parameters of :class:`DynamicsEnsemble`; JSON-serialisable with :meth:`to_dict`.

    The trainer sets ``state_dim`` and ``action_dim`` from its data; every other field is a
    flag of ``s2p-gym train dynamics``.
    """

    state_dim: Suppress[int | None] = None
    """Size ``ns`` of the flattened state (unset until the data is known)."""
    action_dim: Suppress[int | None] = None
    """Size ``na`` of the action (unset until the data is known)."""
    members: int = 7
    """Ensemble size ``N`` (paper: 7)."""
    hidden: int = 256
    """Width of each hidden layer (paper: 256)."""
    layers: int = 3
    """Number of hidden layers (paper: 3)."""
    activation: Literal["swish", "relu"] = "swish"
    """``swish`` (SiLU, the authors' and MOPO's) or ``relu``."""
    weight_decay: tuple[float, ...] | None = None
    """L2 coefficient per weight matrix (``layers + 1`` values, the output's last); unset
    gives MOPO's ``2.5e-5, 5e-5, 7.5e-5, ..., 1e-4``."""
    init_max_logstd: float = 1.0
    """Initial value of the learnable upper log-std bound."""
    init_min_logstd: float = -5.0
    """Initial value of the learnable lower log-std bound."""

    def __post_init__(self) -> None:
        for name in ("state_dim", "action_dim", "members", "hidden", "layers"):
            value = getattr(self, name)
            if value is not None and int(value) < 1:
                raise ValueError(f"EnsembleConfig.{name} must be >= 1, got {value}.")
        if self.activation not in _ACTIVATIONS:
            raise ValueError(
                f"Unknown activation {self.activation!r}; expected one of {sorted(_ACTIVATIONS)}."
            )
        if self.weight_decay is not None:
            self.weight_decay = tuple(float(value) for value in self.weight_decay)
            if len(self.weight_decay) != self.layers + 1:
                raise ValueError(
                    f"Expected {self.layers + 1} weight-decay values (one per weight matrix), "
                    f"got {len(self.weight_decay)}."
                )
        if not self.init_min_logstd < self.init_max_logstd:
            raise ValueError(
                f"init_min_logstd ({self.init_min_logstd}) must be below init_max_logstd "
                f"({self.init_max_logstd})."
            )

    @property
    def layer_decay(self) -> tuple[float, ...]:
        """The L2 coefficient of each weight matrix: ``weight_decay`` or MOPO's for ``layers``.

        Resolved here rather than in ``__post_init__`` so that a config built with another
        ``layers`` (``--layers 4``) gets MOPO's values for that depth."""
        if self.weight_decay is not None:
            return self.weight_decay
        return _mopo_weight_decay(self.layers)

    @property
    def input_dim(self) -> int:
        """``ns + na``."""
        return self.state_dim + self.action_dim

    @property
    def target_dim(self) -> int:
        """``ns + 1``: state delta and reward."""
        return self.state_dim + 1

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for JSON)."""
        data = dataclasses.asdict(self)
        data["weight_decay"] = list(self.layer_decay)  # a checkpoint names its exact decay
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnsembleConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error, not silently dropped (a
        missing one takes its default)."""
        fields = [field.name for field in dataclasses.fields(cls)]
        return config_from_dict(cls, data, "EnsembleConfig", optional=fields)


@dataclass
class DynamicsPrediction:
    """What :meth:`DynamicsEnsemble.predict` returns; numpy arrays or torch tensors, as given.

    Attributes:
        next_state: ``(B, ns)`` raw next states.
        reward: ``(B,)`` raw rewards (not penalised).
        member: ``(B,)`` int64, the member each sample came from.
        uncertainty: ``{"max_var", "ens_var", "average"}`` -> ``(B,)``, in normalised units.
    """

    next_state: np.ndarray | torch.Tensor
    reward: np.ndarray | torch.Tensor
    member: np.ndarray | torch.Tensor
    uncertainty: dict[str, np.ndarray | torch.Tensor]

    def penalized_reward(self, kind: str, penalty: float) -> np.ndarray | torch.Tensor:
        """``reward - penalty * uncertainty[kind]`` (see :func:`penalized_reward`)."""
        return penalized_reward(self, kind, penalty)


def penalized_reward(
    prediction: DynamicsPrediction, kind: str, penalty: float
) -> np.ndarray | torch.Tensor:
    """MOPO's penalised reward ``r - lambda * u`` (paper: lambda = 2, finger-spin 1).

    ``kind`` is one of :data:`UNCERTAINTY_TYPES`.
    """
    if kind not in UNCERTAINTY_TYPES:
        raise ValueError(f"Unknown uncertainty {kind!r}; expected one of {UNCERTAINTY_TYPES}.")
    if not math.isfinite(penalty):
        raise ValueError(f"Expected a finite penalty, got {penalty}.")
    return prediction.reward - penalty * prediction.uncertainty[kind]


def uncertainties(mean: torch.Tensor, log_std: torch.Tensor) -> dict[str, torch.Tensor]:
    """Every :data:`UNCERTAINTY_TYPES` entry, ``(B,)``, of the members' predictions ``mean``
    and ``log_std`` (each ``(N, B, ns + 1)``, normalised; the module docstring defines them)."""
    max_var = torch.linalg.vector_norm(log_std.exp(), dim=-1).amax(dim=0)
    spread = mean - mean.mean(dim=0, keepdim=True)
    ens_var = torch.linalg.vector_norm(spread, dim=-1).amax(dim=0)
    return {"max_var": max_var, "ens_var": ens_var, "average": 0.5 * (max_var + ens_var)}


def gaussian_nll(mean: torch.Tensor, log_std: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``(N,)``: per member, the diagonal-Gaussian NLL averaged over samples and dimensions.

    ``mean``/``log_std`` are ``(N, B, D)``; ``target`` is ``(B, D)`` or ``(N, B, D)``.
    """
    z = (target - mean) * torch.exp(-log_std)
    return (0.5 * z.square() + log_std).mean(dim=(1, 2)) + _HALF_LOG_2PI


def _soft_clamp(x: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    # PETS/MOPO: smooth bounds keep a gradient everywhere and let the bounds themselves learn.
    x = high - F.softplus(high - x)
    return low + F.softplus(x - low)


class DynamicsEnsemble(nn.Module):
    """``N`` Gaussian MLPs over ``(delta next state, reward)``, vectorised over members.

    Statistics (``input_mean``/``input_std`` over ``[s, a]``, ``target_mean``/``target_std``
    over ``[s' - s, r]``) are buffers set by :meth:`set_statistics` and saved with the model;
    ``elites`` (the members :meth:`predict` draws from) is a buffer too.
    """

    def __init__(self, config: EnsembleConfig) -> None:
        super().__init__()
        if not isinstance(config, EnsembleConfig):
            raise ValueError(f"Expected an EnsembleConfig, got {type(config).__name__}.")
        if config.state_dim is None or config.action_dim is None:
            raise ValueError(
                "EnsembleConfig.state_dim and action_dim must be set to build an ensemble, "
                "e.g. dataclasses.replace(config, state_dim=ns, action_dim=na)."
            )
        self.config = config
        self._activation = _ACTIVATIONS[config.activation]
        n, sizes = config.members, [config.input_dim] + [config.hidden] * config.layers
        sizes.append(2 * config.target_dim)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            weight = torch.empty(n, fan_in, fan_out)
            # MOPO's initialisation: truncated normal with std 1 / (2 sqrt(fan_in)).
            std = 1.0 / (2.0 * math.sqrt(fan_in))
            nn.init.trunc_normal_(weight, std=std, a=-2 * std, b=2 * std)
            self.weights.append(nn.Parameter(weight))
            # (N, 1, out) broadcasts over the batch inside baddbmm without an expand.
            self.biases.append(nn.Parameter(torch.zeros(n, 1, fan_out)))
        # Shared by the members, as in MOPO's BNN.
        d = config.target_dim
        self.max_logstd = nn.Parameter(torch.full((1, 1, d), float(config.init_max_logstd)))
        self.min_logstd = nn.Parameter(torch.full((1, 1, d), float(config.init_min_logstd)))
        self.register_buffer("input_mean", torch.zeros(config.input_dim))
        self.register_buffer("input_std", torch.ones(config.input_dim))
        self.register_buffer("target_mean", torch.zeros(d))
        self.register_buffer("target_std", torch.ones(d))
        self.register_buffer("elites", torch.arange(n, dtype=torch.int64))

    # -- properties and statistics --------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        """Device of the parameters."""
        return self.max_logstd.device

    @property
    def members(self) -> int:
        """Ensemble size ``N``."""
        return self.config.members

    def parameter_count(self) -> int:
        """Number of trainable parameter values (all members)."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def set_statistics(
        self,
        states: np.ndarray,
        actions: np.ndarray,
        next_states: np.ndarray,
        rewards: np.ndarray,
    ) -> None:
        """Sets the standardisation of inputs and targets from training transitions.

        ``states``/``next_states`` ``(M, ns)``, ``actions`` ``(M, na)``, ``rewards`` ``(M,)``.
        """
        states, actions, next_states, rewards = (
            np.asarray(x, dtype=np.float64) for x in (states, actions, next_states, rewards)
        )
        self._check_transitions(states, actions, next_states, rewards)
        inputs = np.concatenate([states, actions], axis=1)
        targets = np.concatenate([next_states - states, rewards[:, None]], axis=1)
        for name, values in (("input", inputs), ("target", targets)):
            mean, std = values.mean(axis=0), values.std(axis=0)
            # A dimension that never moves in the data is left unscaled.
            std = constant_safe_std(std)
            getattr(self, f"{name}_mean").copy_(torch.from_numpy(mean))
            getattr(self, f"{name}_std").copy_(torch.from_numpy(std))

    def set_elites(self, members: np.ndarray | list[int]) -> None:
        """Restricts the members :meth:`predict` draws from (MOPO keeps the 5 best of 7)."""
        members = np.unique(np.asarray(members, dtype=np.int64))
        if members.ndim != 1 or len(members) == 0:
            raise ValueError("Expected a non-empty list of member indices.")
        if members.min() < 0 or members.max() >= self.members:
            raise ValueError(f"Elite indices must lie in [0, {self.members}), got {members}.")
        self.elites = torch.from_numpy(members).to(self.elites.device)

    def _check_transitions(self, states, actions, next_states, rewards) -> None:
        ns, na = self.config.state_dim, self.config.action_dim
        if states.ndim != 2 or states.shape[1] != ns or len(states) == 0:
            raise ValueError(f"Expected states of shape (M, {ns}), got {states.shape}.")
        if next_states.shape != states.shape:
            raise ValueError(
                f"Expected next states of shape {states.shape}, got {next_states.shape}."
            )
        if actions.shape != (len(states), na):
            raise ValueError(
                f"Expected actions of shape ({len(states)}, {na}), got {actions.shape}."
            )
        if rewards.shape != (len(states),):
            raise ValueError(f"Expected rewards of shape ({len(states)},), got {rewards.shape}.")
        named = {"states": states, "actions": actions, "next states": next_states}
        for name, x in (named | {"rewards": rewards}).items():
            if not np.isfinite(x).all():
                raise ValueError(f"The {name} contain NaN or inf.")

    def normalise_inputs(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``(..., ns + na)``: standardised ``[s, a]``."""
        return (torch.cat([states, actions], dim=-1) - self.input_mean) / self.input_std

    def normalise_targets(
        self, states: torch.Tensor, next_states: torch.Tensor, rewards: torch.Tensor
    ) -> torch.Tensor:
        """``(..., ns + 1)``: standardised ``[s' - s, r]``, the space :meth:`forward` predicts."""
        targets = torch.cat([next_states - states, rewards.unsqueeze(-1)], dim=-1)
        return (targets - self.target_mean) / self.target_std

    # -- model ----------------------------------------------------------------------------------
    def network(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean, log_std)``, each ``(N, B, ns + 1)``, of standardised inputs ``(B, ns + na)``
        (one batch shared by all members) or ``(N, B, ns + na)`` (one batch per member).

        No validation: this is the training loop's entry point.
        """
        x = inputs
        if x.ndim == 2:
            # A stride-0 view: the shared batch is not copied once per member.
            x = x.unsqueeze(0).expand(self.config.members, -1, -1)
        last = len(self.weights) - 1
        # Without autograd the activation may overwrite its input: one allocation less per
        # layer in the synthetic env's inner loop.
        inplace = not torch.is_grad_enabled()
        for index, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(bias, x, weight)
            if index < last:
                x = self._activation(x, inplace=inplace)
        mean, log_std = x.chunk(2, dim=-1)
        return mean, _soft_clamp(log_std, self.min_logstd, self.max_logstd)

    def forward(
        self, states: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean, log_std)``, each ``(N, B, ns + 1)``, in the normalised target space.

        ``states``/``actions`` are raw, ``(B, ns)``/``(B, na)`` (every member sees the batch) or
        ``(N, B, ns)``/``(N, B, na)`` (a batch per member).
        """
        self._check_inputs(states, actions, allow_members=True)
        return self.network(self.normalise_inputs(states, actions))

    def regularisation(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(weight decay, sum max_logstd - sum min_logstd)``: MOPO's two extra loss terms.

        The decay is ``sum_l wd_l * ||W_l||^2 / 2`` over all members (TensorFlow's l2_loss).
        """
        decay = sum(
            coefficient * 0.5 * weight.square().sum()
            for coefficient, weight in zip(self.config.layer_decay, self.weights, strict=True)
        )
        return decay, self.max_logstd.sum() - self.min_logstd.sum()

    # -- prediction -----------------------------------------------------------------------------
    def _check_inputs(self, states, actions, allow_members: bool = False) -> None:
        ns, na, n = self.config.state_dim, self.config.action_dim, self.config.members
        if allow_members and states.ndim == 3:
            if states.shape[0] != n or states.shape[2] != ns:
                raise ValueError(
                    f"Expected states of shape (B, {ns}) or ({n}, B, {ns}), got "
                    f"{tuple(states.shape)}."
                )
        elif states.ndim != 2 or states.shape[1] != ns:
            raise ValueError(f"Expected states of shape (B, {ns}), got {tuple(states.shape)}.")
        if tuple(actions.shape) != (*states.shape[:-1], na):
            raise ValueError(
                f"Expected actions of shape {(*states.shape[:-1], na)} to match states of shape "
                f"{tuple(states.shape)}, got {tuple(actions.shape)}."
            )
        if states.shape[-2] == 0:
            raise ValueError("Expected at least one state; got an empty batch.")
        finite = np.isfinite if isinstance(states, np.ndarray) else torch.isfinite
        if not (finite(states).all() and finite(actions).all()):
            raise ValueError("Expected finite states and actions; got NaN or inf.")

    def _as_tensor(self, x: np.ndarray | torch.Tensor) -> torch.Tensor:
        # Float32 CPU arrays become tensors sharing their memory; anything else is cast once.
        if isinstance(x, np.ndarray):
            x = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
        return x.to(device=self.device, dtype=torch.float32)

    def _pick_members(self, batch: int, generator, members) -> torch.Tensor:
        device = self.device
        if members is not None:
            picked = torch.as_tensor(
                members.cpu() if torch.is_tensor(members) else np.asarray(members),
                dtype=torch.int64,
            )
            if picked.ndim == 0:
                picked = picked.expand(batch)
            if picked.shape != (batch,):
                raise ValueError(
                    f"Expected one member index or {batch} of them, got shape "
                    f"{tuple(picked.shape)}."
                )
            if picked.min() < 0 or picked.max() >= self.members:
                raise ValueError(f"Member indices must lie in [0, {self.members}).")
            return picked.to(device)
        if isinstance(generator, np.random.Generator):
            index = torch.from_numpy(generator.integers(0, len(self.elites), batch))
        elif isinstance(generator, torch.Generator):
            index = torch.randint(
                len(self.elites), (batch,), generator=generator, device=generator.device
            )
        else:
            raise ValueError(
                "Expected a numpy or torch random generator to draw the members (or members=); "
                f"got {type(generator).__name__}."
            )
        return self.elites[index.to(device)]

    @staticmethod
    def _noise(shape: tuple[int, int], generator, device: torch.device) -> torch.Tensor:
        if isinstance(generator, np.random.Generator):
            return torch.from_numpy(generator.standard_normal(shape, dtype=np.float32)).to(device)
        if isinstance(generator, torch.Generator):
            return torch.randn(shape, generator=generator, device=generator.device).to(device)
        raise ValueError(
            "deterministic=False samples the Gaussian: expected a numpy or torch random "
            f"generator, got {type(generator).__name__}."
        )

    def predict(
        self,
        states: np.ndarray | torch.Tensor,
        actions: np.ndarray | torch.Tensor,
        generator: np.random.Generator | torch.Generator | None = None,
        members: int | np.ndarray | torch.Tensor | None = None,
        deterministic: bool = True,
    ) -> DynamicsPrediction:
        """One model step from raw ``states`` ``(B, ns)`` and ``actions`` ``(B, na)``.

        Each sample uses one member, drawn uniformly among :attr:`elites` with ``generator``
        unless ``members`` (one index or ``(B,)``) names it; ``deterministic`` returns that
        member's mean, otherwise a sample of its Gaussian (also drawn with ``generator``).
        Numpy inputs give numpy outputs; torch inputs give (inference-mode) tensors on the
        model's device. See :class:`DynamicsPrediction`.
        """
        numpy_in = not torch.is_tensor(states)
        if numpy_in:
            if torch.is_tensor(actions):
                raise TypeError("Expected states and actions of one kind (numpy or torch).")
            states, actions = np.asarray(states), np.asarray(actions)
        elif not torch.is_tensor(actions):
            raise TypeError("Expected states and actions of one kind (numpy or torch).")
        self._check_inputs(states, actions)
        with torch.inference_mode():
            s, a = self._as_tensor(states), self._as_tensor(actions)
            batch = s.shape[0]
            mean, log_std = self.network(self.normalise_inputs(s, a))
            member = self._pick_members(batch, generator, members)
            rows = torch.arange(batch, device=s.device)
            chosen = mean[member, rows]
            if not deterministic:
                noise = self._noise(tuple(chosen.shape), generator, s.device)
                chosen = chosen + log_std[member, rows].exp() * noise
            raw = torch.addcmul(self.target_mean, chosen, self.target_std)
            ns = self.config.state_dim
            next_state, reward = s + raw[:, :ns], raw[:, ns]
            uncertainty = uncertainties(mean, log_std)
        if numpy_in:
            return DynamicsPrediction(
                next_state=next_state.cpu().numpy(),
                reward=reward.cpu().numpy(),
                member=member.cpu().numpy(),
                uncertainty={k: v.cpu().numpy() for k, v in uncertainty.items()},
            )
        return DynamicsPrediction(next_state, reward, member, uncertainty)

    # -- checkpoints ----------------------------------------------------------------------------
    def save(self, directory: str | os.PathLike) -> Path:
        """Writes ``dynamics.safetensors`` (weights, log-std bounds, statistics, elites) and
        ``dynamics.json`` (format tag and config) into ``directory``."""
        meta = {"format": DYNAMICS_FORMAT, "config": self.config.to_dict()}
        return save_tensors(directory, _CHECKPOINT_NAME, self.state_dict(), meta)

    @classmethod
    def load(
        cls, directory: str | os.PathLike, device: str | torch.device = "cpu"
    ) -> DynamicsEnsemble:
        """Rebuilds an ensemble saved by :meth:`save`, on ``device``, in eval mode."""
        tensors, meta = load_tensors(directory, _CHECKPOINT_NAME)
        if meta.get("format") != DYNAMICS_FORMAT:
            raise ValueError(
                f"{Path(directory) / (_CHECKPOINT_NAME + '.json')} has format "
                f"{meta.get('format')!r}, expected {DYNAMICS_FORMAT!r}."
            )
        model = cls(EnsembleConfig.from_dict(meta["config"]))
        # The elites buffer may be shorter than N: size it before the strict load.
        model.elites = torch.empty_like(tensors["elites"])
        model.load_state_dict(tensors, strict=True)
        return model.to(device).eval()
