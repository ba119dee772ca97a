"""Offline RL learners on frame-stacked pixels or latent features: BC, IQL and CQL.

All three share one layout, that of DrQ(-v2): a :class:`~s2p_gym.offline.encoder.PixelEncoder`
turns the (optionally randomly shifted) frame stack into a feature ``z``; the critic's loss
trains the encoder, while the actor and the value function read ``z`` detached, so the
policy cannot reshape the features to its liking. Target critics are target *heads* on the
online encoder's features of the next observation (DrQ-v2 does the same), which saves a
second encoder per learner.

A learner is built from the observation shape, the action size and its own config. An
observation shape ``(3k, H, W)`` trains on pixels through the encoder above; a shape ``(D,)``
trains on latent features (the paper's protocol: a pretrained latent model's features,
:mod:`s2p_gym.offline.latent_features`), which the MLPs read directly, batches then carrying
``latent``/``next_latent`` instead of ``pixels``/``next_pixels``. Each learner takes its
config (:class:`BCConfig`, :class:`IQLConfig`, :class:`CQLConfig`, whose docstrings give the
losses); it offers

- ``update(batch) -> dict[str, float]``: one gradient step on a batch in the layout of
  :meth:`s2p_gym.data.loader.OfflineData.sample` (``pixels``, ``next_pixels``, ``action``,
  ``reward``, ``terminal``; ``timeout`` is ignored: a truncated episode's next observation is
  real, so the learners bootstrap through it);
- ``act(observation) -> np.ndarray``: deterministic actions for one ``(3k, H, W)`` uint8
  stack or ``(D,)`` latent, or a batch of them;
- ``tensors()``/``load_tensors()`` for resumable checkpoints (networks and optimisers) and
  ``save()``/:func:`load_algorithm` for a policy file (safetensors + JSON, no pickle).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from s2p_gym.checkpoint import (
    load_tensors,
    module_state_from_tensors,
    module_to_tensors,
    optimizer_from_tensors,
    optimizer_to_tensors,
    save_tensors,
)
from s2p_gym.models.actor_critic import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    Actor,
    TwinCritic,
    adam,
    mlp,
    polyak_update,
)
from s2p_gym.offline.encoder import PixelEncoder, random_shift

__all__ = [
    "ALGORITHMS",
    "BC",
    "CQL",
    "IQL",
    "ActorCriticConfig",
    "Algo",
    "BCConfig",
    "CQLConfig",
    "IQLConfig",
    "LearnerConfig",
    "OfflineAlgorithm",
    "config_from_saved",
    "load_algorithm",
    "make_algorithm",
]

PIXEL_ENCODER_SETTINGS = ("feature_dim", "encoder_channels", "augment")
"""The :class:`LearnerConfig` fields of the pixel encoder, unused by learners on latents."""
STANDARDIZE_EPSILON = 1e-3
"""Added to the std of a vector observation, so that a constant entry stays finite
(d3rlpy's ``eps``)."""


@dataclass
class LearnerConfig:
    """What every learner shares: the pixel encoder, the MLP width and the augmentation.

    The paper's learners use MLPs of 1024x1024 on a pretrained latent model's features; here
    they run on such features (``experiment --latent-model``, where the encoder settings are
    unused) or on pixels through a small DrQ-style encoder trained by the learner's own loss.
    """

    hidden: int = 256
    """Width of the two hidden layers of every MLP (paper: 1024; 256 keeps CPU runs short)."""
    feature_dim: int = 50
    """Size of the encoder's feature (DrQ: 50)."""
    encoder_channels: int = 32
    """Channels of each of the encoder's four stride-2 convolutions."""
    augment: bool = True
    """Random-shift (pad 4, random crop) both observations of every batch, as in DrQ."""
    standardize: bool = True
    """On vector observations (states, latent features): feed the MLPs ``(x - mean) / std``
    with the mean and std of the training data (:meth:`OfflineAlgorithm.fit_standardizer`;
    d3rlpy's ``StandardObservationScaler``). States mix scales: reacher's target offset
    varies by 0.16, its unbounded shoulder angle by 3. Unused on pixels."""


@dataclass
class BCConfig(LearnerConfig):
    """Behaviour cloning: regress the dataset's actions from pixels.

    ``pi(z) = tanh(mlp(z))`` with ``z = enc(aug(o))``; encoder and actor minimise together

    ``L = E_(o,a)~D || pi(z) - a ||^2``

    with one Adam. No reward is used: BC is the floor an offline RL method should beat on
    mixed and expert data.
    """

    lr: float = 3e-4
    """Adam learning rate of encoder and actor."""


@dataclass
class ActorCriticConfig(LearnerConfig):
    """What IQL and CQL share: twin critics with Polyak target heads, an actor, two Adams.

    The critics' loss alone trains the encoder (with the critics, at ``lr_q``); the actor
    reads the features detached. The paper's optimiser: Adam 3e-4 (Q) and 1e-4 (pi).
    """

    lr_q: float = 3e-4
    """Adam learning rate of encoder and critics (IQL: and value)."""
    lr_pi: float = 1e-4
    """Adam learning rate of the actor (CQL: and of the entropy temperature)."""
    gamma: float = 0.99
    """Discount."""
    tau: float = 0.005
    """Polyak rate of the target critic heads: ``Q-bar <- (1 - tau) Q-bar + tau Q``."""


@dataclass
class IQLConfig(ActorCriticConfig):
    """Implicit Q-Learning (Kostrikov et al., 2022) on pixel features.

    With ``z = enc(aug(o))``, ``z' = enc(aug(o'))`` (no gradient) and target heads ``Q-bar``:

    - value, an upper expectile of the in-sample Q (no action outside the data is queried):
      ``L_V = E[ |expectile - 1(u < 0)| u^2 ]``, ``u = min_i Q-bar_i(z, a) - V(z)``;
    - twin critics towards the value of the next observation:
      ``L_Q = sum_i E[ (Q_i(z, a) - r - gamma (1 - d) V(z'))^2 ]``; this loss alone trains the
      encoder;
    - advantage-weighted regression of a Gaussian policy with a tanh-squashed mean:
      ``L_pi = -E[ min(exp(temperature (min_i Q-bar_i(z, a) - V(z))), max_weight)
      log pi(a | z) ]``.
    """

    expectile: float = 0.7
    """Expectile of the value regression (0.5 would be the mean, SARSA)."""
    temperature: float = 3.0
    """Inverse temperature beta of the advantage weights ``exp(beta * A)``."""
    max_weight: float = 100.0
    """Clip of the advantage weights."""


@dataclass
class CQLConfig(ActorCriticConfig):
    """Conservative Q-Learning, CQL(H) (Kumar et al., 2020), on a SAC learner over pixels.

    With ``z = enc(aug(o))``, ``z' = enc(aug(o'))`` (no gradient), a tanh-Gaussian actor and
    the SAC temperature ``T`` (tuned towards entropy ``-|A|``):

    - soft Bellman target: ``y = r + gamma (1 - d) (min_i Q-bar_i(z', a') - T log pi(a'|z'))``
      with ``a' ~ pi(.|z')``;
    - conservative penalty, pushing Q down on actions the policy and a uniform proposal like
      and up on the dataset's: ``P_i = E_s[ log int exp Q_i(z, a) da - Q_i(z, a_data) ]``.
      The log-integral is importance-sampled from ``N = sampled_actions`` actions of each of
      three proposals, uniform on ``[-1, 1]^|A|``, ``pi(.|z)`` and ``pi(.|z')``, as
      ``logsumexp_j (Q_i(z, a_j) - log q(a_j)) - log 3N``;
    - critics (and encoder): ``L_Q = sum_i E[(Q_i(z, a) - y)^2] + alpha sum_i P_i``;
    - actor after the critic step: ``L_pi = E[T log pi(a~|z) - min_i Q_i(z, a~)]``,
      ``a~ ~ pi(.|z)`` reparameterised, ``z`` detached;
    - temperature: ``L_T = -E[log T (log pi(a~|z) - |A|)]``.
    """

    alpha: float = 1.0
    """Weight of the conservative penalty, fixed (the paper's Lagrange variant tunes it)."""
    sampled_actions: int = 10
    """Actions sampled per state for each of the penalty's three proposals."""
    initial_temperature: float = 0.1
    """Initial SAC entropy temperature ``T``."""


class _Scalar(nn.Module):
    """One learnable scalar, as a module so that it saves and moves like the networks."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = nn.Parameter(torch.tensor(float(value)))


class Standardizer(nn.Module):
    """``(x - mean) / std`` per entry, the encoder of vector observations. The statistics are
    buffers: they travel with checkpoints and policy files, so a loaded policy acts on raw
    observations as the trained one did. Identity until fitted."""

    def __init__(self, size: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


class GaussianPolicy(nn.Module):
    """IQL's policy: ``N(tanh(mlp(z)), diag(exp(log_std)))`` with a state-free log-std.

    The mean is squashed but the density is not, so the log-likelihood of dataset actions at
    the bounds ``+-1`` stays finite (a tanh-Gaussian's would diverge there).
    """

    def __init__(self, feature_dim: int, action_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp(feature_dim, action_dim, hidden)
        self.log_std = nn.Parameter(torch.zeros(action_dim))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """The mean action (the deterministic policy)."""
        return torch.tanh(self.net(z))

    def log_prob(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``log pi(action | z)``, summed over action dimensions."""
        std = self.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp()
        return torch.distributions.Normal(self(z), std).log_prob(action).sum(-1)


def _gradient_step(optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()


class OfflineAlgorithm:
    """What the three learners share: batches to tensors, augmentation, act, save and load.

    Subclasses fill :attr:`networks` and :attr:`optimizers` in ``_build`` and implement
    :meth:`update` and ``_policy_action``.

    Args:
        obs_shape: ``(3 * frame_stack, H, W)`` of the pixel observations.
        action_dim: Size of the actions (in ``[-1, 1]``).
        config: The learner's settings, an instance of its :attr:`config_class` (default:
            that class's defaults).
        device: Torch device the networks live on.
        seed: Seeds the augmentation's shifts (network initialisation and policy sampling use
            the global torch RNG: call ``torch.manual_seed`` before building).
    """

    name: ClassVar[str] = ""
    config_class: ClassVar[type[LearnerConfig]] = LearnerConfig

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        action_dim: int,
        config: LearnerConfig | None = None,
        device: str | torch.device = "cpu",
        seed: int = 0,
    ) -> None:
        obs_shape = tuple(int(size) for size in obs_shape)
        if len(obs_shape) == 3 and obs_shape[1] != obs_shape[2]:
            raise ValueError(f"Expected square frames, got observations of shape {obs_shape}.")
        if len(obs_shape) not in (1, 3) or min(obs_shape) < 1:
            raise ValueError(
                f"Expected observations of shape (3k, H, W) (pixels) or (D,) (latent "
                f"features), got {obs_shape}."
            )
        if config is not None and type(config) is not self.config_class:
            raise TypeError(
                f"{type(self).__name__} takes a {self.config_class.__name__}, got a "
                f"{type(config).__name__}."
            )
        self.obs_shape = obs_shape
        self.action_dim = int(action_dim)
        self.config = config or self.config_class()
        self.device = torch.device(device)
        # Shifts are drawn on the CPU whatever the device: one generator state to checkpoint.
        self.augment_generator = torch.Generator().manual_seed(seed)
        self.networks: dict[str, nn.Module] = {}
        self.optimizers: dict[str, torch.optim.Optimizer] = {}
        self._build()
        for network in self.networks.values():
            network.to(self.device)
        self._make_optimizers()

    # -- to be provided by each learner -------------------------------------------------

    def _build(self) -> None:
        raise NotImplementedError

    def _make_optimizers(self) -> None:
        raise NotImplementedError

    def _policy_action(self, z: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        """One gradient step; returns the losses as floats."""
        raise NotImplementedError

    # -- shared ----------------------------------------------------------------------------

    @property
    def on_latents(self) -> bool:
        """Whether observations are latent feature vectors rather than pixel stacks."""
        return len(self.obs_shape) == 1

    @property
    def observation_key(self) -> str:
        """The batch entry holding observations: ``pixels`` or ``latent``."""
        return "latent" if self.on_latents else "pixels"

    @property
    def feature_size(self) -> int:
        """Size of what the MLPs read: the latent itself, or the pixel encoder's feature."""
        return self.obs_shape[0] if self.on_latents else self.config.feature_dim

    def _encoder(self) -> nn.Module:
        if self.on_latents:  # the vector is the feature (the paper's protocol on latents)
            return Standardizer(self.obs_shape[0]) if self.config.standardize else nn.Identity()
        return PixelEncoder(
            self.obs_shape[0],
            self.obs_shape[1],
            channels=self.config.encoder_channels,
            feature_dim=self.config.feature_dim,
        )

    def _build_encoder_and_critics(self) -> None:
        """The encoder, twin critic heads and their frozen Polyak copy (IQL and CQL)."""
        feature, hidden = self.feature_size, self.config.hidden
        self.networks["encoder"] = self._encoder()
        self.networks["critic"] = TwinCritic(feature, self.action_dim, hidden)
        self.networks["critic_target"] = TwinCritic(feature, self.action_dim, hidden)
        self.networks["critic_target"].load_state_dict(self.networks["critic"].state_dict())
        self.networks["critic_target"].requires_grad_(False)

    def fit_standardizer(self, observations: np.ndarray) -> None:
        """Sets the vector observations' standardisation to the mean and std (plus
        :data:`STANDARDIZE_EPSILON`) of ``observations`` ``(N, D)``, a sample of the training
        data; a no-op on pixels or with ``standardize`` off."""
        encoder = self.networks["encoder"]
        if not isinstance(encoder, Standardizer):
            return
        values = np.asarray(observations, np.float64)
        if values.ndim != 2 or values.shape[1] != self.obs_shape[0] or len(values) < 2:
            raise ValueError(
                f"Expected (N >= 2, {self.obs_shape[0]}) observations to standardise with, got "
                f"{values.shape}."
            )
        with torch.no_grad():
            encoder.mean.copy_(torch.as_tensor(values.mean(0)))
            encoder.std.copy_(torch.as_tensor(values.std(0) + STANDARDIZE_EPSILON))

    def _tensors_of(self, batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """The batch on the device as ``obs``/``next_obs``: pixels stay uint8 (4x fewer bytes
        to move) and are shifted; latents become float32."""
        key = self.observation_key
        if key not in batch:
            raise ValueError(
                f"This {self.name} learner was built for {key} observations "
                f"{self.obs_shape}; the batch has {sorted(batch)}."
            )
        observations, next_observations = batch[key], batch[f"next_{key}"]
        if tuple(observations.shape[1:]) != self.obs_shape:
            differs = "latent size" if self.on_latents else "frame_stack or image size"
            raise ValueError(
                f"This {self.name} learner was built for observations {self.obs_shape}, got "
                f"a batch of {tuple(observations.shape[1:])} ({differs} differs)."
            )

        def to_device(array, dtype=None) -> torch.Tensor:
            tensor = torch.as_tensor(np.ascontiguousarray(array))
            return tensor.to(self.device, dtype=dtype, non_blocking=True)

        if self.on_latents:
            obs = to_device(observations, torch.float32)
            next_obs = to_device(next_observations, torch.float32)
        else:
            obs = self._augment(to_device(observations))
            next_obs = self._augment(to_device(next_observations))
        out = {
            "obs": obs,
            "next_obs": next_obs,
            "action": to_device(batch["action"], torch.float32),
            "reward": to_device(batch["reward"], torch.float32).reshape(-1),
            # Only a terminal stops bootstrapping; a timeout's next observation is real.
            "not_done": 1.0 - to_device(batch["terminal"], torch.float32).reshape(-1),
        }
        return out

    def _augment(self, pixels: torch.Tensor) -> torch.Tensor:
        if not self.config.augment:
            return pixels
        return random_shift(pixels, 4, self.augment_generator)

    @torch.no_grad()
    def act(self, observation: np.ndarray) -> np.ndarray:
        """Deterministic actions for one observation (a ``(3k, H, W)`` uint8 stack or a
        ``(D,)`` latent) or a batch of them.

        Returns float32 ``(action_dim,)`` or ``(B, action_dim)`` in ``[-1, 1]``.
        """
        array = np.asarray(observation)
        single = array.ndim == len(self.obs_shape)
        tensor = torch.as_tensor(array[None] if single else array).to(self.device)
        if self.on_latents:
            tensor = tensor.float()
        action = self._policy_action(self.networks["encoder"](tensor)).float().cpu().numpy()
        return action[0] if single else action

    def description(self) -> dict:
        """What :func:`load_algorithm` needs to rebuild this learner (JSON-able)."""
        return {
            "algo": self.name,
            "obs_shape": list(self.obs_shape),
            "action_dim": self.action_dim,
            "config": asdict(self.config),
        }

    def tensors(self, optimizers: bool = True) -> tuple[dict[str, torch.Tensor], dict]:
        """Networks (and optimiser states) as named tensors, plus the optimisers' metadata."""
        tensors: dict[str, torch.Tensor] = {}
        for name, network in self.networks.items():
            tensors |= module_to_tensors(network, name)
        meta: dict = {}
        if optimizers:
            for name, optimizer in self.optimizers.items():
                optimizer_tensors, meta[name] = optimizer_to_tensors(optimizer, f"opt_{name}")
                tensors |= optimizer_tensors
        return tensors, meta

    def load_tensors(self, tensors: dict[str, torch.Tensor], meta: dict | None = None) -> None:
        """Restores :meth:`tensors` (the optimisers only where ``meta`` is given)."""
        for name, network in self.networks.items():
            network.load_state_dict(module_state_from_tensors(tensors, name))
        for name, optimizer in self.optimizers.items():
            if meta and name in meta:
                # load_state_dict moves Adam's moments onto the parameters' device.
                optimizer_from_tensors(optimizer, f"opt_{name}", tensors, meta[name])

    def save(self, directory: str | Path, name: str = "policy", extra: dict | None = None) -> Path:
        """Writes the networks (no optimisers) as ``<name>.safetensors`` + ``<name>.json``."""
        tensors, _ = self.tensors(optimizers=False)
        return save_tensors(directory, name, tensors, {**self.description(), **(extra or {})})


class BC(OfflineAlgorithm):
    """Behaviour cloning; the loss is that of :class:`BCConfig`."""

    name = "bc"
    config_class = BCConfig
    config: BCConfig

    def _build(self) -> None:
        config = self.config
        self.networks["encoder"] = self._encoder()
        self.networks["actor"] = nn.Sequential(
            mlp(self.feature_size, self.action_dim, config.hidden), nn.Tanh()
        )

    def _make_optimizers(self) -> None:
        parameters = [p for name in ("encoder", "actor") for p in self.networks[name].parameters()]
        self.optimizers["bc"] = adam(parameters, self.config.lr)

    def _policy_action(self, z: torch.Tensor) -> torch.Tensor:
        return self.networks["actor"](z)

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        """One step of the MSE regression."""
        data = self._tensors_of(batch)
        prediction = self.networks["actor"](self.networks["encoder"](data["obs"]))
        loss = F.mse_loss(prediction, data["action"])
        _gradient_step(self.optimizers["bc"], loss)
        return {"bc_mse": loss.item()}


class IQL(OfflineAlgorithm):
    """Implicit Q-Learning; the losses are those of :class:`IQLConfig`.

    Value and actor read ``z`` detached, so the three losses touch disjoint parameters and one
    backward pass of their sum gives each optimiser its own gradient. The policy is a
    :class:`GaussianPolicy`.
    """

    name = "iql"
    config_class = IQLConfig
    config: IQLConfig

    def _build(self) -> None:
        config, feature = self.config, self.feature_size
        self._build_encoder_and_critics()
        self.networks["value"] = mlp(feature, 1, config.hidden)
        self.networks["actor"] = GaussianPolicy(feature, self.action_dim, config.hidden)

    def _make_optimizers(self) -> None:
        config, net = self.config, self.networks
        critic_parameters = [*net["encoder"].parameters(), *net["critic"].parameters()]
        self.optimizers["critic"] = adam(critic_parameters, config.lr_q)
        self.optimizers["value"] = adam(net["value"].parameters(), config.lr_q)
        self.optimizers["actor"] = adam(net["actor"].parameters(), config.lr_pi)

    def _policy_action(self, z: torch.Tensor) -> torch.Tensor:
        return self.networks["actor"](z)

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        """One IQL step on value, actor and critics (see the class docstring)."""
        config, net, data = self.config, self.networks, self._tensors_of(batch)
        action = data["action"]
        z = net["encoder"](data["obs"])
        z_detached = z.detach()
        with torch.no_grad():
            next_value = net["value"](net["encoder"](data["next_obs"])).squeeze(-1)
            target = data["reward"] + config.gamma * data["not_done"] * next_value
            target_q = torch.min(*net["critic_target"](z_detached, action))

        value = net["value"](z_detached).squeeze(-1)
        difference = target_q - value
        expectile_weight = torch.abs(config.expectile - (difference < 0).float())
        value_loss = (expectile_weight * difference.square()).mean()

        with torch.no_grad():
            advantage = target_q - value
            # exp(min(x, log w_max)) == min(exp(x), w_max), without overflowing to inf.
            weight = torch.exp(
                (config.temperature * advantage).clamp(max=math.log(config.max_weight))
            )
        actor_loss = -(weight * net["actor"].log_prob(z_detached, action)).mean()

        q1, q2 = net["critic"](z, action)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)

        for optimizer in self.optimizers.values():
            optimizer.zero_grad(set_to_none=True)
        (value_loss + actor_loss + critic_loss).backward()
        for optimizer in self.optimizers.values():
            optimizer.step()
        polyak_update(net["critic_target"], net["critic"], config.tau)
        return {
            "critic": critic_loss.item(),
            "value": value_loss.item(),
            "actor": actor_loss.item(),
            "q_mean": q1.mean().item(),
            "adv_weight": weight.mean().item(),
        }


class CQL(OfflineAlgorithm):
    """Conservative Q-Learning; the losses are those of :class:`CQLConfig`.

    The SAC temperature is the learnable scalar ``log_alpha`` (the name its checkpoints use).
    """

    name = "cql"
    config_class = CQLConfig
    config: CQLConfig

    def _build(self) -> None:
        config, feature = self.config, self.feature_size
        self._build_encoder_and_critics()
        self.networks["actor"] = Actor(feature, self.action_dim, config.hidden)
        self.networks["log_alpha"] = _Scalar(math.log(config.initial_temperature))
        self.target_entropy = -float(self.action_dim)

    def _make_optimizers(self) -> None:
        config, net = self.config, self.networks
        critic_parameters = [*net["encoder"].parameters(), *net["critic"].parameters()]
        self.optimizers["critic"] = adam(critic_parameters, config.lr_q)
        self.optimizers["actor"] = adam(net["actor"].parameters(), config.lr_pi)
        self.optimizers["alpha"] = adam(net["log_alpha"].parameters(), config.lr_pi)

    def _policy_action(self, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.networks["actor"](z)[0])

    def _sample_repeated(self, z: torch.Tensor, repeats: int):
        """``repeats`` policy actions per row of ``z`` (row-major), with their log-probs."""
        return self.networks["actor"].sample(z.repeat_interleave(repeats, dim=0))

    def _proposals(
        self, z: torch.Tensor, z_next: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The penalty's ``3N`` actions per state (uniform, ``pi(.|z)``, ``pi(.|z')``; stacked
        proposal-major, ``(3 B N, |A|)``) and their log-densities ``(B, 3N)``."""
        batch_size, samples = len(z), self.config.sampled_actions
        uniform = torch.rand(batch_size * samples, self.action_dim, device=self.device) * 2 - 1
        uniform_log_density = torch.full(
            (batch_size, samples), -self.action_dim * math.log(2.0), device=self.device
        )
        policy_action, policy_log_prob = self._sample_repeated(z, samples)
        next_policy_action, next_policy_log_prob = self._sample_repeated(z_next, samples)
        proposals = torch.cat([uniform, policy_action, next_policy_action])
        log_density = torch.cat(
            [
                uniform_log_density,
                policy_log_prob.view(batch_size, samples),
                next_policy_log_prob.view(batch_size, samples),
            ],
            dim=1,
        )
        return proposals, log_density

    def _conservative_penalty(
        self,
        z: torch.Tensor,
        data_q: tuple[torch.Tensor, torch.Tensor],
        proposals: torch.Tensor,
        log_density: torch.Tensor,
    ) -> torch.Tensor:
        """``sum_i P_i`` of :class:`CQLConfig`, importance-sampled from the proposals."""
        batch_size, samples = len(z), self.config.sampled_actions
        # (3 B N, |A|) proposal-major -> (B, 3N, |A|) in the order of log_density; all 3N
        # actions at the current observation in one critic call (gradient to z).
        per_state = proposals.view(3, batch_size, samples, -1).transpose(0, 1)
        proposal_q = self.networks["critic"].per_state(
            z, per_state.reshape(batch_size, 3 * samples, -1)
        )
        penalty = torch.zeros((), device=self.device)
        for q_data, q_proposal in zip(data_q, proposal_q, strict=True):
            log_integral = torch.logsumexp(q_proposal - log_density, dim=1) - math.log(3 * samples)
            penalty = penalty + (log_integral - q_data).mean()
        return penalty

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        """One CQL step on critics (with encoder), actor and temperature."""
        config, net, data = self.config, self.networks, self._tensors_of(batch)
        temperature = net["log_alpha"].value.exp().detach()
        z = net["encoder"](data["obs"])
        z_detached = z.detach()
        with torch.no_grad():
            z_next = net["encoder"](data["next_obs"])
            next_action, next_log_prob = net["actor"].sample(z_next)
            next_q = torch.min(*net["critic_target"](z_next, next_action))
            soft_next_value = next_q - temperature * next_log_prob
            target = data["reward"] + config.gamma * data["not_done"] * soft_next_value
            proposals, log_density = self._proposals(z_detached, z_next)

        q1, q2 = net["critic"](z, data["action"])
        bellman = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        penalty = self._conservative_penalty(z, (q1, q2), proposals, log_density)
        critic_loss = bellman + config.alpha * penalty
        _gradient_step(self.optimizers["critic"], critic_loss)

        new_action, log_prob = net["actor"].sample(z_detached)
        new_q = torch.min(*net["critic"](z_detached, new_action))
        actor_loss = (temperature * log_prob - new_q).mean()
        _gradient_step(self.optimizers["actor"], actor_loss)

        log_temperature = net["log_alpha"].value
        temperature_loss = -(log_temperature * (log_prob.detach() + self.target_entropy)).mean()
        _gradient_step(self.optimizers["alpha"], temperature_loss)
        polyak_update(net["critic_target"], net["critic"], config.tau)
        return {
            "critic": critic_loss.item(),
            "bellman": bellman.item(),
            "cql_penalty": penalty.item(),
            "actor": actor_loss.item(),
            "temperature": temperature.item(),
            "q_mean": q1.mean().item(),
        }


ALGORITHMS: dict[str, type[OfflineAlgorithm]] = {cls.name: cls for cls in (BC, IQL, CQL)}
"""The learners by name: the one table that the train config's settings groups, its ``algo``
choices, the command line and the experiment runner are derived from."""
Algo = Literal[tuple(ALGORITHMS)]
"""The learners' names."""


def make_algorithm(
    algo: Algo,
    obs_shape: tuple[int, ...],
    action_dim: int,
    config: LearnerConfig | None = None,
    device: str | torch.device = "cpu",
    seed: int = 0,
) -> OfflineAlgorithm:
    """Builds ``"bc"``, ``"iql"`` or ``"cql"`` (``config``: its :attr:`config_class`)."""
    if algo not in ALGORITHMS:
        raise ValueError(f"Unknown algorithm {algo!r}; choose one of {', '.join(ALGORITHMS)}.")
    return ALGORITHMS[algo](obs_shape, action_dim, config, device, seed)


def config_from_saved(algo: Algo, saved: dict[str, Any], source: str = "") -> LearnerConfig:
    """The learner config of a policy file's JSON (its ``config``).

    Raises:
        ValueError: the file holds no ``config``: a policy file written by s2p-gym before 0.1.0.
    """
    if "config" not in saved:
        raise ValueError(
            f"{source or 'The policy file'} was written by s2p-gym before 0.1.0 (its settings "
            "are not under 'config'), a layout this release does not read. Train the learner "
            "again with this release."
        )
    return ALGORITHMS[algo].config_class(**saved["config"])


def load_algorithm(
    directory: str | Path, name: str = "policy", device: str | torch.device = "cpu"
) -> OfflineAlgorithm:
    """Rebuilds a learner written by :meth:`OfflineAlgorithm.save`, ready to ``act``."""
    tensors, saved = load_tensors(directory, name)
    algo = saved["algo"]
    if algo not in ALGORITHMS:
        raise ValueError(
            f"{directory}/{name}.json names learner {algo!r}; expected one of "
            f"{', '.join(ALGORITHMS)}."
        )
    algorithm = make_algorithm(
        algo,
        tuple(saved["obs_shape"]),
        saved["action_dim"],
        config_from_saved(algo, saved, f"{directory}/{name}.json"),
        device,
    )
    algorithm.load_tensors({k: v.float() for k, v in tensors.items()})
    return algorithm
