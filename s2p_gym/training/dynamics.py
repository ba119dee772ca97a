"""``s2p-gym train dynamics``: fit the probabilistic dynamics ensemble on an offline dataset.

Read top to bottom: the configs, the MOPO-style fit (:class:`_EnsembleFit`, the loop in
:func:`_fit`), the rollout evaluation (:func:`evaluate`), then the commands :func:`train` and
:func:`evaluate_checkpoint`. The ensemble and its uncertainty follow the paper's section 3.2.

Two splits, for two purposes:

- **evaluation episodes**: whole episodes (``evaluation_fraction`` of them, via
  :func:`~s2p_gym.data.episodes.split_episodes`) never seen in training; multi-step
  rollouts are scored on them (``split.json``, ``evaluation.json``);
- **early-stopping holdout** (MOPO): of the remaining transitions, a random 20 %
  (``early_stopping_fraction``) capped at 1000 (``early_stopping_max``). Each epoch scores
  every member's holdout MSE; a member that improves by more than 1 % is snapshotted, and
  training stops after ``patience`` epochs in which no member improved.
  The snapshots (each member's best) are what is saved.

Loss per step (MOPO): the Gaussian NLL of each member averaged over batch and dimensions,
summed over members, ``+ 0.01 * (sum max_logstd - sum min_logstd)`` and the per-layer L2
decay of :class:`~s2p_gym.models.dynamics.EnsembleConfig`. Each member sees the training set
in its own random order each epoch (independent shuffles, as MBPO's PyTorch port, rather than
MOPO's bootstrap resampling, which would leave a third of the data unseen per member).

The run folder (:class:`~s2p_gym.training.run.Run`) holds the trained ensemble,
``dynamics.safetensors``/``.json`` (load with ``DynamicsEnsemble.load(out)``), ``split.json``,
``log.csv`` (one row per epoch), ``evaluation.json``, ``summary.json`` and ``checkpoints/``
(ensemble and training state at an epoch's end, to resume from).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import torch

from s2p_gym.checkpoint import (
    load_tensors,
    optimizer_from_tensors,
    optimizer_to_tensors,
    save_tensors,
)
from s2p_gym.config import ComputeConfig, Inline
from s2p_gym.data.episodes import split_episodes
from s2p_gym.data.ids import dataset_name
from s2p_gym.data.loader import OfflineData, load_offline_data
from s2p_gym.devices import resolve_compute
from s2p_gym.evaluation.generator_quality import evaluation_episodes
from s2p_gym.io import write_json
from s2p_gym.models.dynamics import DynamicsEnsemble, EnsembleConfig, gaussian_nll
from s2p_gym.training.run import Run, RunConfig

__all__ = [
    "DynamicsEvaluateConfig",
    "DynamicsTrainConfig",
    "episode_transitions",
    "evaluate",
    "evaluate_checkpoint",
    "train",
    "train_on_data",
]

MODEL_FILE = "dynamics.json"
"""The ensemble's file (with ``dynamics.safetensors``): in every checkpoint and, once
trained, in the run folder itself."""
TRAINER = "trainer"
"""``trainer.safetensors``/``.json``: the optimiser, each member's best and the counters."""
_ROLLOUT_CHUNK = 4096  # start states rolled out at once: bounds the (N, B, hidden) activations


@dataclass
class DynamicsTrainConfig:
    """Fit the probabilistic dynamics ensemble on an offline dataset's states."""

    dataset: str = "s2p/reacher-easy-random"
    """Minari dataset id (pixels + state, or states only: only the states are used)."""
    model: Inline[EnsembleConfig] = field(default_factory=EnsembleConfig)
    """The ensemble (paper: 7 members of 3 hidden layers of 256)."""
    batch_size: int = 256
    """Transitions per member per gradient step (MOPO: 256)."""
    lr: float = 1e-3
    """Adam learning rate (MOPO: 1e-3)."""
    max_epochs: int | None = None
    """Epochs at most; unset: until early stopping or ``max_steps``."""
    max_steps: int | None = 10_000
    """Gradient steps at most, so that CPU runs stay short; unset: no cap."""
    early_stopping_fraction: float = 0.2
    """Share of the training transitions held out for early stopping (MOPO: 0.2)..."""
    early_stopping_max: int = 1000
    """... capped at this many transitions (MOPO: 1000)."""
    patience: int = 5
    """Stop after this many epochs in which no member's holdout MSE improved (MOPO: 5)."""
    improvement: float = 0.01
    """Relative decrease of a member's holdout MSE that counts as improving (MOPO: 1 %)."""
    logstd_bound_weight: float = 0.01
    """Weight of ``sum max_logstd - sum min_logstd`` in the loss (MOPO/PETS: 0.01)."""
    elites: int | None = None
    """Keep the best this-many members (by holdout MSE) for ``predict`` to draw from
    (MOPO: 5 of 7); unset keeps all (the paper draws among all 7)."""
    evaluation_fraction: float = 0.1
    """Share of whole episodes held out from training for the rollout evaluation."""
    horizons: tuple[int, ...] = (1, 5)
    """Rollout horizons of the evaluation (paper: 1, and 5 tested)."""
    checkpoint_every: int = 1000
    """Gradient steps between checkpoints (taken at the end of the epoch that crosses them)."""
    seed: int = 0
    """Seed of the splits, the initialisation, the shuffles and the evaluation's members."""
    run: Inline[RunConfig] = field(default_factory=lambda: RunConfig(out="runs/dynamics/{dataset}"))
    """Run folder (the ensemble, split, log, evaluation, checkpoints), resume, device, threads."""

    def __post_init__(self) -> None:
        members = self.model.members
        if self.elites is not None and not 1 <= self.elites <= members:
            raise ValueError(f"elites must lie in [1, {members}] (or unset), got {self.elites}.")
        for name in (
            "batch_size",
            "early_stopping_max",
            "checkpoint_every",
            "max_epochs",
            "max_steps",
        ):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}.")
        _check_horizons(self.horizons)


@dataclass
class DynamicsEvaluateConfig:
    """Score a trained ensemble's open-loop rollouts against 'the state does not change'."""

    checkpoint: str = "runs/dynamics/reacher-easy-random"
    """Folder of a trained ensemble (``DynamicsEnsemble.load``)."""
    dataset: str = "s2p/reacher-easy-random"
    """Dataset to roll out on; its held-out episodes when the checkpoint's ``split.json``
    names it, otherwise every episode."""
    horizons: tuple[int, ...] = (1, 5)
    """Rollout horizons."""
    max_episodes: int = 20
    """Episodes to use at most."""
    seed: int = 0
    """Seed of the members drawn along the rollouts."""
    json: str | None = None
    """Write the figures here; unset: ``<checkpoint>/evaluation.json``."""
    progress: bool = True
    """Show the dataset-loading progress bar."""
    compute: Inline[ComputeConfig] = field(default_factory=ComputeConfig)
    """Device and CPU threads of the ensemble (it runs in float32 at any precision)."""

    def __post_init__(self) -> None:
        _check_horizons(self.horizons)


def _check_horizons(horizons: tuple[int, ...]) -> None:
    if not horizons or min(horizons) < 1:
        raise ValueError(f"Expected one or more positive horizons, got {horizons}.")


def episode_transitions(data: OfflineData, episode_starts: np.ndarray) -> np.ndarray:
    """Indices of the transitions that belong to the given episodes."""
    return np.flatnonzero(np.isin(data.episode_start[data.obs_index], episode_starts))


# -- fit --------------------------------------------------------------------------------------
class _EnsembleFit:
    """The ensemble being fitted, its data as standardised tensors, and the training state
    that a checkpoint holds (optimiser, each member's best snapshot, counters, RNG)."""

    def __init__(
        self, data: OfflineData, transitions: np.ndarray, config: DynamicsTrainConfig, device
    ) -> None:
        transitions = np.asarray(transitions, dtype=np.int64)
        count = len(transitions)
        holdout_size = min(int(config.early_stopping_fraction * count), config.early_stopping_max)
        if holdout_size < 1 or holdout_size >= count:
            raise ValueError(
                f"{count} transitions with early_stopping_fraction="
                f"{config.early_stopping_fraction} leave "
                f"{holdout_size} for early stopping; expected at least one held out and one "
                "to train on."
            )
        self.rng = np.random.default_rng([config.seed, 0xD1])
        order = self.rng.permutation(count)
        holdout, train_rows = transitions[order[:holdout_size]], transitions[order[holdout_size:]]
        frames = data.obs_index
        model_config = dataclasses.replace(
            config.model, state_dim=data.states.shape[1], action_dim=data.actions.shape[1]
        )
        # Build under a forked RNG: a seeded initialisation without touching the caller's
        # global torch seed (train_on_data runs inside other programs).
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.model = DynamicsEnsemble(model_config)
        self.model.set_statistics(
            data.states[frames[train_rows]],
            data.actions[train_rows],
            data.states[frames[train_rows] + 1],
            data.rewards[train_rows],
        )
        self.model.to(device).train()
        self.device = device
        self.x_train, self.y_train = self._tensors(data, train_rows)
        self.x_hold, self.y_hold = self._tensors(data, holdout)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        members = model_config.members
        # The per-member tensors (weights, biases) are snapshotted row by row; the shared
        # log-std bounds keep their final values, as in MOPO.
        self.per_member = [
            p for p in self.model.parameters() if p.ndim == 3 and p.shape[0] == members
        ]
        self.best_parameters = [p.detach().clone() for p in self.per_member]
        self.best_mse = torch.full((members,), float("inf"), device=device)
        self.epoch = self.step = self.epochs_since_improvement = 0

    def _tensors(self, data: OfflineData, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        # Standardised once up front: a step is then two gathers and the network.
        def as_tensor(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).to(self.device)

        state = as_tensor(data.states[data.obs_index[rows]])
        next_state = as_tensor(data.states[data.obs_index[rows] + 1])
        with torch.no_grad():
            x = self.model.normalise_inputs(state, as_tensor(data.actions[rows]))
            y = self.model.normalise_targets(state, next_state, as_tensor(data.rewards[rows]))
        return x, y

    @property
    def train_count(self) -> int:
        return len(self.x_train)

    def shuffles(self) -> torch.Tensor:
        """``(N, train_count)``: each member's own order of the training set for one epoch."""
        base = np.tile(np.arange(self.train_count), (self.model.members, 1))
        return torch.from_numpy(self.rng.permuted(base, axis=1)).to(self.device)

    def gradient_step(self, rows: torch.Tensor, logstd_bound_weight: float) -> tuple[float, float]:
        """One Adam step on the ``(N, B)`` training rows; returns ``(mean NLL, loss)``."""
        mean, log_std = self.model.network(self.x_train[rows])
        nll = gaussian_nll(mean, log_std, self.y_train[rows])
        decay, bounds = self.model.regularisation()
        loss = nll.sum() + logstd_bound_weight * bounds + decay
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.step += 1
        return nll.detach().mean().item(), loss.item()

    def holdout_scores(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(N,)`` holdout MSE and NLL of each member."""
        with torch.no_grad():
            mean, log_std = self.model.network(self.x_hold)
            mse = (mean - self.y_hold).square().mean(dim=(1, 2))
            return mse, gaussian_nll(mean, log_std, self.y_hold)

    def end_epoch(self, improvement: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Snapshots the members whose holdout MSE improved; returns the holdout scores."""
        self.epoch += 1
        mse, nll = self.holdout_scores()
        improved = mse < self.best_mse * (1 - improvement)
        if improved.any():
            self.best_mse = torch.where(improved, mse, self.best_mse)
            for saved, parameter in zip(self.best_parameters, self.per_member, strict=True):
                saved[improved] = parameter.detach()[improved]
            self.epochs_since_improvement = 0
        else:
            self.epochs_since_improvement += 1
        return mse, nll

    def stop_reason(self, config: DynamicsTrainConfig) -> str | None:
        """Why training is over at the end of this epoch (None: it goes on)."""
        if self.epochs_since_improvement > config.patience:
            return "early_stopping"
        if config.max_steps is not None and self.step >= config.max_steps:
            return "max_steps"
        if config.max_epochs is not None and self.epoch >= config.max_epochs:
            return "max_epochs"
        return None

    def save(self, folder: Path, dataset: str) -> None:
        """Writes the ensemble (:data:`MODEL_FILE`) and the training state (:data:`TRAINER`)."""
        self.model.save(folder)
        tensors, optimizer = optimizer_to_tensors(self.optimizer, "optimizer")
        for index, saved in enumerate(self.best_parameters):
            tensors[f"best_parameters.{index}"] = saved
        tensors["best_mse"] = self.best_mse
        counters = {"epoch": self.epoch, "step": self.step}
        meta = {
            **counters,
            "epochs_since_improvement": self.epochs_since_improvement,
            "dataset": dataset,
            "rng": self.rng.bit_generator.state,
            "optimizer": optimizer,
        }
        save_tensors(folder, TRAINER, tensors, meta)

    def load(self, folder: Path, dataset: str) -> None:
        """Restores what :meth:`save` wrote, after checking it was fitted on the same data."""
        tensors, meta = load_tensors(folder, TRAINER)
        saved = DynamicsEnsemble.load(folder, device=self.device)
        statistics = ("input_mean", "input_std", "target_mean", "target_std")
        same_data = meta["dataset"] == dataset and all(
            torch.equal(getattr(saved, name), getattr(self.model, name)) for name in statistics
        )
        if saved.config.to_dict() != self.model.config.to_dict() or not same_data:
            raise ValueError(
                f"{folder} was fitted with {saved.config} on {meta['dataset']}; resume it with "
                "the same dataset and model flags, or train into another --out."
            )
        self.model.load_state_dict(saved.state_dict())
        optimizer_from_tensors(self.optimizer, "optimizer", tensors, meta["optimizer"])
        for index, saved_parameter in enumerate(self.best_parameters):
            saved_parameter.copy_(tensors[f"best_parameters.{index}"])
        self.best_mse = tensors["best_mse"].to(self.device)
        self.epoch, self.step = meta["epoch"], meta["step"]
        self.epochs_since_improvement = meta["epochs_since_improvement"]
        self.rng.bit_generator.state = meta["rng"]

    def finish(self, elites: int | None) -> dict:
        """Puts each member's best snapshot in place, picks the elites; returns the figures."""
        with torch.no_grad():
            for saved, parameter in zip(self.best_parameters, self.per_member, strict=True):
                parameter.copy_(saved)
        mse, holdout_nll = self.holdout_scores()
        if elites is not None:
            self.model.set_elites(torch.argsort(mse)[:elites].cpu().numpy())
        self.model.eval()
        return {
            "epochs": self.epoch,
            "steps": self.step,
            "train_transitions": self.train_count,
            "holdout_transitions": len(self.x_hold),
            "holdout_mse": mse.tolist(),
            "holdout_mse_mean": mse.mean().item(),
            "holdout_nll": holdout_nll.tolist(),
            "elites": self.model.elites.tolist(),
            "parameters": self.model.parameter_count(),
        }


def _start_fit(
    data: OfflineData,
    transitions: np.ndarray,
    config: DynamicsTrainConfig,
    run: Run | None = None,
) -> _EnsembleFit:
    """The fit of an ensemble on ``transitions`` of ``data``, restored from the ``run``'s
    checkpoint when it resumes (refused there when the checkpoint was fitted otherwise)."""
    device = run.device if run is not None else resolve_compute(config.run, autocasts=False).device
    fit = _EnsembleFit(data, transitions, config, device)
    if run is not None and run.checkpoint is not None:
        fit.load(run.checkpoint, config.dataset)
    return fit


def _fit(
    fit: _EnsembleFit, config: DynamicsTrainConfig, run: Run | None = None
) -> tuple[DynamicsEnsemble, dict]:
    """Trains the ensemble of ``fit``; returns it and its figures. With a ``run``:
    checkpoints, logs and shows progress."""
    batches_per_epoch = math.ceil(fit.train_count / config.batch_size)
    stop_reason = fit.stop_reason(config) if fit.epoch else None  # a finished run resumed
    if run is not None:
        steps = run.steps(config.max_steps, initial=fit.step)
    else:
        steps = itertools.count(fit.step + 1)
    start, epoch_start = time.perf_counter(), fit.step  # steps done when the epoch began
    for step in steps if stop_reason is None else ():
        position = step - 1 - epoch_start  # batches of this epoch already done
        if position == 0:
            shuffles, nll_sum, loss_sum = fit.shuffles(), 0.0, 0.0
        rows = shuffles[:, position * config.batch_size : (position + 1) * config.batch_size]
        nll, loss = fit.gradient_step(rows, config.logstd_bound_weight)
        nll_sum, loss_sum = nll_sum + nll, loss_sum + loss
        final = run.final_step if run is not None else step == config.max_steps
        if position + 1 < batches_per_epoch and not final:
            continue

        mse, holdout_nll = fit.end_epoch(config.improvement)
        stop_reason = fit.stop_reason(config)
        if run is not None:
            row = {
                "epoch": fit.epoch,
                "step": step,
                "train_nll": nll_sum / (position + 1),
                "train_loss": loss_sum / (position + 1),
                "holdout_mse": mse.mean().item(),
                "holdout_mse_best": fit.best_mse.mean().item(),
                "holdout_nll": holdout_nll.mean().item(),
                "epochs_since_improvement": fit.epochs_since_improvement,
                "seconds": round(time.perf_counter() - start, 3),
            }
            run.log("log", row)
            run.postfix(nll=nll_sum / (position + 1), hold_mse=row["holdout_mse"])
            every = config.checkpoint_every
            if stop_reason is not None or final or step // every > epoch_start // every:
                run.save_checkpoint(step, partial(fit.save, dataset=config.dataset))
        epoch_start = step
        if stop_reason is not None:
            break
    return fit.model, {"stop_reason": stop_reason, **fit.finish(config.elites)}


def train_on_data(
    data: OfflineData,
    config: DynamicsTrainConfig | None = None,
    transitions: np.ndarray | None = None,
) -> DynamicsEnsemble:
    """Fits an ensemble in memory on ``transitions`` of ``data`` (default: all of them).

    Uses every field of ``config`` but ``dataset``, ``horizons``, ``evaluation_fraction`` and
    ``checkpoint_every``, and of its ``run`` only the device and threads; writes nothing.
    Returns the ensemble in eval mode.
    """
    config = config or DynamicsTrainConfig()
    if transitions is None:
        transitions = np.arange(len(data))
    return _fit(_start_fit(data, transitions, config), config)[0]


# -- evaluation -------------------------------------------------------------------------------
def _rollout(
    model: DynamicsEnsemble,
    states: np.ndarray,
    actions: np.ndarray,
    rng: np.random.Generator | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The state after ``h`` steps and the reward of the last, from ``states`` ``(B, ns)`` with
    ``actions`` ``(B, h, na)``: one member drawn per sample and step, its mean (``rng``), or
    the mean of all members (``rng`` None)."""
    ns = model.config.state_dim
    next_state, reward = states, np.zeros(len(states), np.float32)
    for k in range(actions.shape[1]):
        if rng is not None:
            prediction = model.predict(next_state, actions[:, k], rng)
            next_state, reward = prediction.next_state, prediction.reward
            continue
        with torch.inference_mode():
            s = torch.from_numpy(np.ascontiguousarray(next_state)).to(model.device)
            a = torch.from_numpy(np.ascontiguousarray(actions[:, k])).to(model.device)
            mean, _ = model.network(model.normalise_inputs(s, a))
            raw = mean.mean(dim=0) * model.target_std + model.target_mean
            next_state = (s + raw[:, :ns]).cpu().numpy()
            reward = raw[:, ns].cpu().numpy()
    return next_state, reward


def _scores(state, reward, true_state, true_reward, state_std) -> dict[str, float]:
    error = state.astype(np.float64) - true_state
    return {
        "state_rmse": float(np.sqrt(np.mean(error**2))),
        "state_rmse_standardised": float(np.sqrt(np.mean((error / state_std) ** 2))),
        "reward_mae": float(np.mean(np.abs(reward.astype(np.float64) - true_reward))),
    }


def evaluate(
    model: DynamicsEnsemble,
    data: OfflineData,
    episode_starts: np.ndarray,
    horizons: tuple[int, ...] = (1, 5),
    seed: int = 0,
) -> dict:
    """Open-loop rollouts with the dataset's actions on the episodes starting at
    ``episode_starts``, scored against the real state ``h`` steps later.

    From every frame ``t`` with ``h`` transitions left in its episode, the ensemble is rolled
    ``h`` steps: ``model`` draws one member per sample and step and uses its mean (what S2P's
    augmentation does), ``model_ensemble_mean`` averages the members' means. ``no_change``
    predicts ``s_{t+h} = s_t`` and the training mean reward. Per horizon: state RMSE raw and in
    units of the training states' std per dimension, and the MAE of the ``h``-th reward.
    """
    ns, na = model.config.state_dim, model.config.action_dim
    if data.states.shape[1] != ns or data.actions.shape[1] != na:
        raise ValueError(
            f"The ensemble expects states of size {ns} and actions of size {na}; the data has "
            f"{data.states.shape[1]} and {data.actions.shape[1]}."
        )
    frame_count = len(data.states)
    transition_of_frame = np.full(frame_count, -1, np.int64)
    transition_of_frame[data.obs_index] = np.arange(len(data))
    starts = data.obs_index[episode_transitions(data, np.asarray(episode_starts))]
    state_std = model.input_std[:ns].cpu().numpy().astype(np.float64)
    mean_reward = float(model.target_mean[ns])
    results: dict[str, dict] = {}
    for h in horizons:
        last = np.minimum(starts + h - 1, frame_count - 1)
        valid = (transition_of_frame[last] >= 0) & (
            data.episode_start[last] == data.episode_start[starts]
        )
        t0 = starts[valid]
        entry: dict = {"starts": int(len(t0))}
        results[str(h)] = entry
        if len(t0) == 0:
            continue
        steps = transition_of_frame[t0[:, None] + np.arange(h)]
        true_state = data.states[t0 + h].astype(np.float64)
        true_reward = data.rewards[steps[:, -1]].astype(np.float64)
        rng = np.random.default_rng([seed, h])
        predicted = {"model": [], "model_ensemble_mean": []}
        for first in range(0, len(t0), _ROLLOUT_CHUNK):
            chunk = slice(first, first + _ROLLOUT_CHUNK)
            s0, actions = data.states[t0[chunk]], data.actions[steps[chunk]]
            predicted["model"].append(_rollout(model, s0, actions, rng))
            predicted["model_ensemble_mean"].append(_rollout(model, s0, actions, None))
        for name, parts in predicted.items():
            state = np.concatenate([p[0] for p in parts])
            reward = np.concatenate([p[1] for p in parts])
            entry[name] = _scores(state, reward, true_state, true_reward, state_std)
        no_change_reward = np.full(len(t0), mean_reward)
        entry["no_change"] = _scores(
            data.states[t0], no_change_reward, true_state, true_reward, state_std
        )
    return {
        "episodes": int(len(episode_starts)),
        "rollout": "open loop with the dataset's actions; model: one member drawn uniformly "
        "per sample and step, its mean; model_ensemble_mean: the mean over members",
        "standardised_by": "per-dimension std of the training states",
        "horizons": results,
    }


# -- commands ---------------------------------------------------------------------------------
def train(config: DynamicsTrainConfig) -> dict:
    """Fits the ensemble of ``config`` in its run folder and evaluates it on the held-out
    episodes; returns the summary (also ``summary.json``)."""
    run = Run(
        config.run.filled(dataset=dataset_name(config.dataset)),
        "dynamics",
        MODEL_FILE,
        autocasts=False,
    )
    if run.checkpoint is None and run.is_main:  # under torchrun, rank 0 alone writes
        # A run that died before its first checkpoint left rows of the log this one restarts.
        (run.out / "log.csv").unlink(missing_ok=True)
    data = load_offline_data(config.dataset)
    train_starts, holdout_starts = split_episodes(data, config.evaluation_fraction, config.seed)
    transitions = episode_transitions(data, train_starts)
    fit = _start_fit(data, transitions, config, run)  # refuses a mismatched resume: no writes yet
    if run.is_main:
        write_json(
            run.out / "split.json",
            {
                "dataset": config.dataset,
                "holdout_episode_starts": holdout_starts.tolist(),
                "train_transitions": int(len(transitions)),
                "evaluation_transitions": int(len(episode_transitions(data, holdout_starts))),
            },
        )
    model, info = _fit(fit, config, run)
    if run.is_main:
        model.save(run.out)
    evaluation = evaluate(model, data, holdout_starts, config.horizons, config.seed)
    evaluation |= {"dataset": config.dataset, "checkpoint": str(run.out), "held_out": True}
    if run.is_main:
        write_json(run.out / "evaluation.json", evaluation)
    summary = {"dataset": config.dataset, **info, "config": asdict(config)}
    summary["evaluation"] = {
        h: {name: entry[name]["state_rmse_standardised"] for name in entry if name != "starts"}
        for h, entry in evaluation["horizons"].items()
    }
    return run.finish(summary)


def evaluate_checkpoint(config: DynamicsEvaluateConfig) -> dict:
    """Runs :func:`evaluate` for a saved ensemble and writes the JSON."""
    checkpoint = Path(config.checkpoint)
    compute = resolve_compute(config.compute, autocasts=False)
    model = DynamicsEnsemble.load(checkpoint, device=compute.device)
    data = load_offline_data(config.dataset, progress=config.progress)
    starts, held_out = evaluation_episodes(data, checkpoint, config.dataset, config.max_episodes)
    results = evaluate(model, data, starts, config.horizons, config.seed)
    results |= {"dataset": config.dataset, "checkpoint": str(checkpoint), "held_out": held_out}
    results["compute"] = compute.describe()
    json_path = Path(config.json) if config.json is not None else checkpoint / "evaluation.json"
    write_json(json_path, results)
    return results
