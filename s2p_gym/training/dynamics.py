"""``s2p-gym train dynamics``: fit the probabilistic dynamics ensemble on an offline dataset.

Read top to bottom: the config, the split, the MOPO-style fit (:func:`train_on_data`), the
rollout evaluation (:func:`evaluate`), then :func:`train` and :func:`evaluate_checkpoint`.

Two splits, for two purposes:

- **evaluation episodes**: whole episodes (``evaluation_fraction`` of them, via
  :func:`~s2p_gym.data.episodes.split_episodes`) never seen in training; multi-step
  rollouts are scored on them (``split.json``, ``evaluation.json``);
- **early-stopping holdout** (MOPO): of the remaining transitions, a random 20 % capped at
  1000. Each epoch scores every member's holdout MSE; a member that improves by more than 1 %
  is snapshotted, and training stops after ``patience`` epochs in which no member improved.
  The snapshots (each member's best) are what is saved.

Loss per step (MOPO): the Gaussian NLL of each member averaged over batch and dimensions,
summed over members, ``+ 0.01 * (sum max_logstd - sum min_logstd)`` and the per-layer L2
decay of :class:`~s2p_gym.models.dynamics.EnsembleConfig`. Each member sees the training set
in its own random order each epoch (independent shuffles, as MBPO's PyTorch port, rather than
MOPO's bootstrap resampling, which would leave a third of the data unseen per member).

The output folder holds ``dynamics.safetensors``/``.json`` (load with
``DynamicsEnsemble.load(out)``), ``split.json``, ``log.csv`` (one row per epoch),
``evaluation.json`` and ``train_summary.json``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from s2p_gym.data.episodes import split_episodes
from s2p_gym.data.loader import OfflineData, load_offline_data
from s2p_gym.devices import resolve_device
from s2p_gym.io import append_csv_row, write_json
from s2p_gym.models.dynamics import DynamicsEnsemble, EnsembleConfig, gaussian_nll

__all__ = [
    "DynamicsEvaluateConfig",
    "DynamicsTrainConfig",
    "episode_transitions",
    "evaluate",
    "evaluate_checkpoint",
    "train",
    "train_on_data",
]

_LOG_HEADER = [
    "epoch",
    "step",
    "train_nll",
    "train_loss",
    "holdout_mse",
    "holdout_mse_best",
    "holdout_nll",
    "epochs_since_improvement",
    "seconds",
]
_ROLLOUT_CHUNK = 4096  # start states rolled out at once: bounds the (N, B, hidden) activations


@dataclass
class DynamicsTrainConfig:
    """Arguments of ``s2p-gym train dynamics``."""

    dataset: str = "s2p/reacher-easy-random"
    """Minari dataset id (pixels + state, or states only: only the states are used)."""
    out: str = "runs/dynamics/reacher-easy-random"
    """Output folder (checkpoint, split, log, evaluation)."""
    members: int = 7
    """Ensemble size (paper: 7)."""
    hidden: int = 256
    """Width of the hidden layers (paper: 256)."""
    layers: int = 3
    """Hidden layers per member (paper: 3)."""
    batch_size: int = 256
    """Transitions per member per gradient step (MOPO: 256)."""
    lr: float = 1e-3
    """Adam learning rate (MOPO: 1e-3)."""
    max_epochs: int = 0
    """Epochs at most; 0: until early stopping or ``max_steps``."""
    max_steps: int = 10_000
    """Gradient steps at most, so that CPU runs stay short (about 30 ms a step at the paper's
    size on one core); 0: no cap."""
    holdout_fraction: float = 0.2
    """Share of the training transitions held out for early stopping (MOPO: 0.2)..."""
    max_holdout: int = 1000
    """... capped at this many transitions (MOPO: 1000)."""
    patience: int = 5
    """Stop after this many epochs in which no member's holdout MSE improved (MOPO: 5)."""
    improvement: float = 0.01
    """Relative decrease of a member's holdout MSE that counts as improving (MOPO: 1 %)."""
    logstd_bound_weight: float = 0.01
    """Weight of ``sum max_logstd - sum min_logstd`` in the loss (MOPO/PETS: 0.01)."""
    elites: int = 0
    """Keep the best this-many members (by holdout MSE) for :meth:`predict` to draw from
    (MOPO: 5 of 7); 0 keeps all (the paper draws among all 7)."""
    evaluation_fraction: float = 0.1
    """Share of whole episodes held out from training for the rollout evaluation."""
    horizons: str = "1,5"
    """Rollout horizons of the evaluation, comma-separated (paper: 1, and 5 tested)."""
    seed: int = 0
    """Seed of the splits, the initialisation, the shuffles and the evaluation's members."""
    device: str = "auto"
    """``auto`` (CUDA when present), ``cpu`` or ``cuda``."""
    threads: int = 0
    """Torch CPU threads; 0 leaves torch's default."""
    progress: bool = True
    """Show tqdm progress bars."""
    force: bool = False
    """Overwrite a dynamics checkpoint already in ``out``."""


@dataclass
class DynamicsEvaluateConfig:
    """Arguments of ``s2p-gym evaluate dynamics``."""

    checkpoint: str = "runs/dynamics/reacher-easy-random"
    """Folder of a trained ensemble (``DynamicsEnsemble.load``)."""
    dataset: str = "s2p/reacher-easy-random"
    """Dataset to roll out on; its held-out episodes when the checkpoint's ``split.json``
    names it, otherwise every episode."""
    horizons: str = "1,5"
    """Rollout horizons, comma-separated."""
    max_episodes: int = 20
    """Episodes to use at most."""
    seed: int = 0
    """Seed of the members drawn along the rollouts."""
    device: str = "cpu"
    """Device to run the ensemble on."""
    json: str = ""
    """Write the figures here (default: ``<checkpoint>/evaluation.json``)."""
    progress: bool = True
    """Show the dataset-loading progress bar."""


def episode_transitions(data: OfflineData, episode_starts: np.ndarray) -> np.ndarray:
    """Indices of the transitions that belong to the given episodes."""
    return np.flatnonzero(np.isin(data.episode_start[data.obs_index], episode_starts))


def _parse_horizons(text: str) -> tuple[int, ...]:
    horizons = tuple(int(h) for h in text.split(",") if h.strip())
    if not horizons or min(horizons) < 1:
        raise ValueError(f"Expected positive comma-separated horizons, got {text!r}.")
    return horizons


# -- fit --------------------------------------------------------------------------------------
def _fit(
    data: OfflineData,
    transitions: np.ndarray,
    config: DynamicsTrainConfig,
    log_path: Path | None = None,
) -> tuple[DynamicsEnsemble, dict]:
    """Trains an ensemble on ``transitions`` of ``data``; returns it and a summary."""
    if config.threads:
        torch.set_num_threads(config.threads)
    device = resolve_device(config.device)
    if not 0 <= config.elites <= config.members:
        raise ValueError(f"elites must lie in [0, {config.members}], got {config.elites}.")
    transitions = np.asarray(transitions, dtype=np.int64)
    count = len(transitions)
    holdout_size = min(int(config.holdout_fraction * count), config.max_holdout)
    if holdout_size < 1 or holdout_size >= count:
        raise ValueError(
            f"{count} transitions with holdout_fraction={config.holdout_fraction} leave "
            f"{holdout_size} for early stopping; expected at least one held out and one to "
            "train on."
        )
    rng = np.random.default_rng([config.seed, 0xD1])
    order = rng.permutation(count)
    holdout, train_rows = transitions[order[:holdout_size]], transitions[order[holdout_size:]]

    frames = data.obs_index
    ns, na = data.states.shape[1], data.actions.shape[1]
    # Build under a forked RNG: a seeded initialisation without touching the caller's global
    # torch seed (train_on_data runs inside other programs).
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = DynamicsEnsemble(
            EnsembleConfig(
                state_dim=ns,
                action_dim=na,
                members=config.members,
                hidden=config.hidden,
                layers=config.layers,
            )
        )
    model.set_statistics(
        data.states[frames[train_rows]],
        data.actions[train_rows],
        data.states[frames[train_rows] + 1],
        data.rewards[train_rows],
    )
    model.to(device).train()

    def tensors(rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        # Standardised once up front: a step is then two gathers and the network.
        def as_tensor(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).to(device)

        state = as_tensor(data.states[frames[rows]])
        with torch.no_grad():
            x = model.normalise_inputs(state, as_tensor(data.actions[rows]))
            y = model.normalise_targets(
                state, as_tensor(data.states[frames[rows] + 1]), as_tensor(data.rewards[rows])
            )
        return x, y

    x_train, y_train = tensors(train_rows)
    x_hold, y_hold = tensors(holdout)

    def holdout_scores() -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            mean, log_std = model.network(x_hold)
            return (mean - y_hold).square().mean(dim=(1, 2)), gaussian_nll(mean, log_std, y_hold)

    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    members = config.members
    # The per-member tensors (weights, biases) are snapshotted row by row; the shared log-std
    # bounds keep their final values, as in MOPO.
    per_member = [p for p in model.parameters() if p.ndim == 3 and p.shape[0] == members]
    snapshot = [p.detach().clone() for p in per_member]
    best = torch.full((members,), float("inf"), device=device)
    epochs_since, epoch, step = 0, 0, 0
    stop_reason = ""
    train_count = len(train_rows)
    base_order = np.tile(np.arange(train_count), (members, 1))
    start = time.perf_counter()
    progress = tqdm(
        total=config.max_steps or None, desc="dynamics", unit="step", disable=not config.progress
    )
    while True:
        if config.max_epochs and epoch >= config.max_epochs:
            stop_reason = "max_epochs"
            break
        shuffles = torch.from_numpy(rng.permuted(base_order, axis=1)).to(device)
        nll_total = loss_total = 0.0
        batches = 0
        for first in range(0, train_count, config.batch_size):
            rows = shuffles[:, first : first + config.batch_size]
            mean, log_std = model.network(x_train[rows])
            nll = gaussian_nll(mean, log_std, y_train[rows])
            decay, bounds = model.regularisation()
            loss = nll.sum() + config.logstd_bound_weight * bounds + decay
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
            batches += 1
            nll_total += nll.detach().mean().item()
            loss_total += loss.item()
            progress.update(1)
            if config.max_steps and step >= config.max_steps:
                break
        epoch += 1
        mse, holdout_nll = holdout_scores()
        improved = mse < best * (1 - config.improvement)
        if improved.any():
            best = torch.where(improved, mse, best)
            for saved, parameter in zip(snapshot, per_member, strict=True):
                saved[improved] = parameter.detach()[improved]
            epochs_since = 0
        else:
            epochs_since += 1
        seconds = time.perf_counter() - start
        row = {
            "epoch": epoch,
            "step": step,
            "train_nll": nll_total / batches,
            "train_loss": loss_total / batches,
            "holdout_mse": mse.mean().item(),
            "holdout_mse_best": best.mean().item(),
            "holdout_nll": holdout_nll.mean().item(),
            "epochs_since_improvement": epochs_since,
            "seconds": round(seconds, 3),
        }
        if log_path is not None:
            append_csv_row(log_path, _LOG_HEADER, [row[key] for key in _LOG_HEADER])
        progress.set_postfix(
            nll=f"{row['train_nll']:.3f}", hold_mse=f"{row['holdout_mse']:.4f}", wait=epochs_since
        )
        if epochs_since > config.patience:
            stop_reason = "early_stopping"
            break
        if config.max_steps and step >= config.max_steps:
            stop_reason = "max_steps"
            break
    progress.close()

    with torch.no_grad():
        for saved, parameter in zip(snapshot, per_member, strict=True):
            parameter.copy_(saved)
    mse, holdout_nll = holdout_scores()
    if config.elites:
        model.set_elites(torch.argsort(mse)[: config.elites].cpu().numpy())
    model.eval()
    elapsed = time.perf_counter() - start
    info = {
        "epochs": epoch,
        "steps": step,
        "stop_reason": stop_reason,
        "train_transitions": int(train_count),
        "holdout_transitions": int(holdout_size),
        "holdout_mse": mse.tolist(),
        "holdout_mse_mean": mse.mean().item(),
        "holdout_nll": holdout_nll.tolist(),
        "elites": model.elites.tolist(),
        "train_seconds": elapsed,
        "steps_per_s": step / max(elapsed, 1e-9),
        "device": str(device),
        "parameters": model.parameter_count(),
    }
    return model, info


def train_on_data(
    data: OfflineData,
    config: DynamicsTrainConfig | None = None,
    transitions: np.ndarray | None = None,
) -> DynamicsEnsemble:
    """Fits an ensemble in memory on ``transitions`` of ``data`` (default: all of them).

    Uses every field of ``config`` but ``dataset``, ``out``, ``force``, ``horizons`` and
    ``evaluation_fraction``; writes nothing. Returns the ensemble in eval mode.
    """
    config = config or DynamicsTrainConfig()
    if transitions is None:
        transitions = np.arange(len(data))
    return _fit(data, transitions, config)[0]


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
    """Trains the ensemble of ``config``, evaluates it on held-out episodes; returns the summary."""
    out = Path(config.out)
    if (out / "dynamics.json").exists() and not config.force:
        raise FileExistsError(f"{out} holds a dynamics checkpoint; pass --force to overwrite it.")
    horizons = _parse_horizons(config.horizons)
    out.mkdir(parents=True, exist_ok=True)
    data = load_offline_data(config.dataset, progress=config.progress)
    train_starts, holdout_starts = split_episodes(data, config.evaluation_fraction, config.seed)
    transitions = episode_transitions(data, train_starts)
    write_json(
        out / "split.json",
        {
            "dataset": config.dataset,
            "holdout_episode_starts": holdout_starts.tolist(),
            "train_transitions": int(len(transitions)),
            "evaluation_transitions": int(len(episode_transitions(data, holdout_starts))),
        },
    )
    log_path = out / "log.csv"
    log_path.unlink(missing_ok=True)  # a forced rerun starts a fresh log, not a longer one
    model, info = _fit(data, transitions, config, log_path)
    model.save(out)
    evaluation = evaluate(model, data, holdout_starts, horizons, config.seed)
    evaluation |= {"dataset": config.dataset, "checkpoint": str(out), "held_out": True}
    write_json(out / "evaluation.json", evaluation)
    summary = {"dataset": config.dataset, **info, "config": asdict(config)}
    summary["evaluation"] = {
        h: {name: entry[name]["state_rmse_standardised"] for name in entry if name != "starts"}
        for h, entry in evaluation["horizons"].items()
    }
    write_json(out / "train_summary.json", summary)
    return summary


def evaluate_checkpoint(config: DynamicsEvaluateConfig) -> dict:
    """Runs :func:`evaluate` for a saved ensemble and writes the JSON."""
    from s2p_gym.evaluation.generator_quality import evaluation_episodes

    checkpoint = Path(config.checkpoint)
    model = DynamicsEnsemble.load(checkpoint, device=config.device)
    data = load_offline_data(config.dataset, progress=config.progress)
    starts, held_out = evaluation_episodes(data, checkpoint, config.dataset, config.max_episodes)
    results = evaluate(model, data, starts, _parse_horizons(config.horizons), config.seed)
    results |= {"dataset": config.dataset, "checkpoint": str(checkpoint), "held_out": held_out}
    write_json(Path(config.json) if config.json else checkpoint / "evaluation.json", results)
    return results
