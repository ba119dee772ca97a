"""Soft Actor-Critic on the state observations of an S2P task: the behaviour policies.

Read top to bottom: the config, the networks, the replay buffer, then :func:`train`. The
policies it leaves are what the expert and mixed datasets are sampled from:

- ``policy/expert.safetensors``: the final actor (the "converged SAC policy" of the paper);
- ``policy/snapshot_<step>.safetensors``: the actor at evenly spaced points of training. The
  mixed datasets draw each episode's policy with the probability of the share of the replay
  buffer it filled (:func:`s2p_gym.data.behaviour.snapshot_weights`), a faithful stand-in for
  sampling a stored replay buffer (paper, section 4.1).

The run folder is the shared one of :class:`~s2p_gym.training.run.Run`. A checkpoint holds
``learner.safetensors``/``.json`` (networks, optimisers, counters, both RNGs) and
``replay.npz``; resuming reloads all of it and starts a fresh episode.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from s2p_gym.checkpoint import (
    load_tensors,
    module_state_from_tensors,
    module_to_tensors,
    optimizer_from_tensors,
    optimizer_to_tensors,
    save_tensors,
)
from s2p_gym.config import Inline
from s2p_gym.io import write_json
from s2p_gym.models.actor_critic import Actor, TwinCritic, adam, polyak_update, save_actor
from s2p_gym.tasks import get_task
from s2p_gym.training.run import Run, RunConfig

CHECKPOINT_MARKER = "learner.json"
"""The file every complete SAC checkpoint holds (with ``learner.safetensors``, ``replay.npz``)."""


@dataclass
class SACConfig:
    """Train state-based SAC on a task of the table: the behaviour policies of its datasets."""

    task: str = "reacher-easy"
    """Task of the table to train on (state observations, the table's action repeat)."""
    total_steps: int = 100_000
    """Environment (policy) steps; the paper's mixed recipe: 100k, 500k for cheetah/finger."""
    learning_starts: int = 5_000
    """Uniform random steps that fill the buffer before learning starts."""
    batch_size: int = 256
    """Transitions per gradient step (one gradient step per environment step)."""
    gamma: float = 0.99
    """Discount."""
    tau: float = 0.005
    """Polyak rate of the target critics."""
    lr: float = 3e-4
    """Adam learning rate of actor, critics and temperature."""
    hidden_size: int = 256
    """Width of the two hidden layers of actor and critics."""
    initial_alpha: float = 0.1
    """Initial entropy temperature (tuned towards entropy -|A|)."""
    snapshots: int = 10
    """Actor snapshots kept along training, for the mixed datasets."""
    snapshot_schedule_steps: int | None = None
    """Steps the snapshots are spread over; unset: ``total_steps``. A run that stops short of
    a longer schedule keeps that schedule's snapshots (how a run stopped early is redone)."""
    checkpoint_every: int = 10_000
    """Steps between resumable checkpoints."""
    eval_every: int = 10_000
    """Steps between evaluations (deterministic actions), logged to ``eval.csv``."""
    eval_episodes: int = 5
    """Episodes per evaluation."""
    seed: int = 0
    """Seed of the env resets, the exploration and the network initialisation."""
    run: Inline[RunConfig] = field(
        default_factory=lambda: RunConfig(out="runs/sac/{task}", device="cpu", threads=1)
    )
    """Run folder (checkpoints, replay buffer, ``eval.csv``, ``policy/``), resume, device,
    threads (one per run leaves the other cores to other runs)."""

    def __post_init__(self) -> None:
        if not 0 <= self.learning_starts < self.total_steps:
            raise ValueError(
                f"Expected 0 <= learning_starts < total_steps, got learning_starts="
                f"{self.learning_starts} and total_steps={self.total_steps}."
            )
        for name in ("batch_size", "hidden_size", "checkpoint_every", "eval_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}.")
        if self.snapshot_schedule_steps is not None and not (
            self.learning_starts < self.snapshot_schedule_steps
        ):
            raise ValueError(
                f"snapshot_schedule_steps must exceed learning_starts ({self.learning_starts}), "
                f"got {self.snapshot_schedule_steps}."
            )
        if self.eval_episodes < 1 or self.snapshots < 0:
            raise ValueError(
                f"Expected eval_episodes >= 1 and snapshots >= 0, got {self.eval_episodes} "
                f"and {self.snapshots}."
            )
        if self.run.device != "cpu":
            # Small networks and one update per environment step: a GPU only adds transfers.
            raise ValueError(
                f"SAC trains on the CPU; got device={self.run.device!r}. Pass --device cpu "
                "(RunConfig(device='cpu'))."
            )


def export_policy(run_dir: str | Path, destination: str | Path, overwrite: bool = False) -> Path:
    """Copies a run's ``policy/`` (card, expert, snapshots) to ``destination`` in float16.

    This is how the policies shipped in ``s2p_gym/policies/shipped/<task>`` are made
    (``datasets/train_policies.sh``).
    """
    source, destination = Path(run_dir) / "policy", Path(destination)
    if not (source / "card.json").is_file():
        raise FileNotFoundError(f"{source} has no card.json: is {run_dir} a finished SAC run?")
    if destination.exists() and not overwrite:
        raise FileExistsError(f"{destination} exists; pass --force to replace it.")
    # Written beside, then swapped in whole: a replaced folder keeps no file of the old run
    # (a stale snapshot beside the new card), and a failed export leaves the old one intact.
    destination.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{destination.name}.", dir=destination.parent))
    try:
        for weights in sorted(source.glob("*.safetensors")):
            tensors, config = load_tensors(source, weights.stem)
            half = {k: v.half() for k, v in tensors.items()}
            save_tensors(staging, weights.stem, half, config)
        (staging / "card.json").write_text((source / "card.json").read_text())
        if destination.exists():
            replaced = staging.with_name(staging.name + ".replaced")
            destination.rename(replaced)
            staging.rename(destination)
            shutil.rmtree(replaced)
        else:
            staging.rename(destination)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return destination


class ReplayBuffer:
    """Fixed-size arrays of state transitions."""

    FIELDS = ("state", "action", "reward", "next_state", "terminal")

    def __init__(self, capacity: int, state_dim: int, action_dim: int) -> None:
        self.capacity, self.size, self.position = capacity, 0, 0
        self.state = np.zeros((capacity, state_dim), np.float32)
        self.action = np.zeros((capacity, action_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.next_state = np.zeros((capacity, state_dim), np.float32)
        self.terminal = np.zeros(capacity, np.float32)

    def add(self, state, action, reward, next_state, terminal) -> None:
        """Stores one transition (the oldest goes once the buffer is full)."""
        i = self.position
        self.state[i], self.action[i], self.reward[i] = state, action, reward
        self.next_state[i], self.terminal[i] = next_state, terminal
        self.position = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> list[torch.Tensor]:
        """A uniform batch, as tensors in :attr:`FIELDS` order."""
        index = rng.integers(0, self.size, batch_size)
        return [torch.from_numpy(getattr(self, name)[index]) for name in self.FIELDS]

    def save(self, path: Path) -> None:
        """Writes the filled part as an ``.npz`` (read back without pickle)."""
        arrays = {name: getattr(self, name)[: self.size] for name in self.FIELDS}
        with open(path, "wb") as handle:
            np.savez(handle, position=np.int64(self.position), **arrays)

    def load(self, path: Path) -> None:
        """Reads what :meth:`save` wrote."""
        with np.load(path, allow_pickle=False) as data:
            self.size = len(data["reward"])
            self.position = int(data["position"])
            for name in self.FIELDS:
                getattr(self, name)[: self.size] = data[name]


def evaluate(actor: Actor, env_id: str, episodes: int, seed: int) -> list[float]:
    """Returns of ``episodes`` episodes with the actor's deterministic actions."""
    import gymnasium as gym

    env = gym.make(env_id, obs_type="state")
    returns = []
    for episode in range(episodes):
        state, _ = env.reset(seed=seed + episode)
        done, episode_return = False, 0.0
        while not done:
            state, reward, terminated, truncated, _ = env.step(actor.act(state, True))
            episode_return += reward
            done = terminated or truncated
        returns.append(episode_return)
    env.close()
    return returns


class _Learner:
    """The networks, their optimisers and one SAC gradient step."""

    def __init__(self, config: SACConfig, state_dim: int, action_dim: int) -> None:
        hidden = config.hidden_size
        self.config = config
        self.actor = Actor(state_dim, action_dim, hidden)
        self.critic = TwinCritic(state_dim, action_dim, hidden)
        self.critic_target = TwinCritic(state_dim, action_dim, hidden)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.log_alpha = torch.tensor(math.log(config.initial_alpha), requires_grad=True)
        self.target_entropy = -float(action_dim)
        self.actor_optimizer = adam(self.actor.parameters(), config.lr)
        self.critic_optimizer = adam(self.critic.parameters(), config.lr)
        self.alpha_optimizer = adam([self.log_alpha], config.lr)

    def update(self, batch: list[torch.Tensor]) -> dict[str, float]:
        state, action, reward, next_state, terminal = batch
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(next_state)
            target_q = torch.min(*self.critic_target(next_state, next_action))
            # Soft Bellman target: r + gamma * (1 - d) * (min Q' - alpha log pi').
            target = reward + self.config.gamma * (1 - terminal) * (
                target_q - alpha * next_log_prob
            )
        q1, q2 = self.critic(state, action)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()

        # The actor's loss reaches the critic's weights, whose gradients the critic's next
        # step would discard: frozen, the backward pass skips them (the same arithmetic).
        self.critic.requires_grad_(False)
        new_action, log_prob = self.actor.sample(state)
        actor_q = torch.min(*self.critic(state, new_action))
        actor_loss = (alpha * log_prob - actor_q).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        self.critic.requires_grad_(True)

        alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        self.alpha_optimizer.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_optimizer.step()

        polyak_update(self.critic_target, self.critic, self.config.tau)
        return {"critic": critic_loss.item(), "actor": actor_loss.item(), "alpha": alpha.item()}

    def tensors(self) -> tuple[dict, dict]:
        """Everything to resume from, as named tensors plus optimiser metadata."""
        tensors = {}
        for name in ("actor", "critic", "critic_target"):
            tensors |= module_to_tensors(getattr(self, name), name)
        tensors["log_alpha"] = self.log_alpha.detach()
        meta = {}
        for name in ("actor_optimizer", "critic_optimizer", "alpha_optimizer"):
            optimizer_tensors, meta[name] = optimizer_to_tensors(getattr(self, name), name)
            tensors |= optimizer_tensors
        return tensors, meta

    def load(self, tensors: dict, meta: dict) -> None:
        for name in ("actor", "critic", "critic_target"):
            getattr(self, name).load_state_dict(module_state_from_tensors(tensors, name))
        with torch.no_grad():
            self.log_alpha.copy_(tensors["log_alpha"])
        for name in ("actor_optimizer", "critic_optimizer", "alpha_optimizer"):
            optimizer_from_tensors(getattr(self, name), name, tensors, meta[name])


def snapshot_schedule(config: SACConfig) -> list[int]:
    """Steps at which actor snapshots are taken: evenly from ``learning_starts`` to the end of
    the schedule (``snapshot_schedule_steps``, else ``total_steps``), up to ``total_steps``."""
    if config.snapshots < 1:
        return []
    end = config.snapshot_schedule_steps or config.total_steps
    points = np.linspace(config.learning_starts, end, config.snapshots + 1)
    return sorted({int(round(p)) for p in points[:-1] if round(p) <= config.total_steps})


def train(config: SACConfig) -> dict:
    """Trains SAC in ``config.run.out`` (checkpoints, ``eval.csv``, ``policy/``,
    ``summary.json``); returns the summary: the policy card plus the run's speed."""
    import gymnasium as gym

    spec = get_task(config.task)
    # --max-minutes stops the run at the first episode end after the time is up, not at any
    # step: a checkpoint between episodes resumes bit for bit (the next episode's reset is
    # the uninterrupted run's), one inside an episode could not restore the simulator's state.
    minutes = config.run.max_minutes
    run_config = dataclasses.replace(config.run.filled(task=spec.name), max_minutes=None)
    run = Run(run_config, f"SAC {spec.name}", CHECKPOINT_MARKER, autocasts=False)
    deadline = None if minutes is None else time.perf_counter() + 60 * minutes
    env = gym.make(spec.env_id, obs_type="state")
    state_dim, action_dim = spec.state_dim, env.action_space.shape[0]
    torch.manual_seed(config.seed)
    learner = _Learner(config, state_dim, action_dim)
    buffer = ReplayBuffer(config.total_steps, state_dim, action_dim)
    rng = np.random.default_rng(config.seed)
    resumed_step, episodes = 0, 0
    if run.checkpoint is not None:
        resumed_step, episodes = _load_checkpoint(run.checkpoint, config, learner, buffer, rng)
    policy = run.out / "policy"
    policy.mkdir(exist_ok=True)
    # Snapshots past the checkpoint were taken by a continuation that was cut short: the
    # resumed run takes its own again (or, finished earlier, none).
    for weights in policy.glob("snapshot_*.safetensors"):
        if int(weights.stem.split("_")[1]) > resumed_step:
            weights.unlink()
            weights.with_suffix(".json").unlink(missing_ok=True)
    schedule = snapshot_schedule(config)

    state, _ = env.reset(seed=config.seed + episodes)  # checkpoints lie between episodes
    episode_return, last_return, losses, out_of_time = 0.0, float("nan"), {}, False
    for step in run.steps(config.total_steps, initial=resumed_step):
        done = step - 1  # steps finished before this one
        if done in schedule:
            save_actor(learner.actor, policy / f"snapshot_{done:07d}", {"step": done})
        if done < config.learning_starts:
            action = rng.uniform(-1, 1, action_dim).astype(np.float32)
        else:
            action = learner.actor.act(state)
        next_state, reward, terminated, truncated, _ = env.step(action)
        # Time-limit truncation is not a terminal: the critic bootstraps through it.
        buffer.add(state, action, reward, next_state, float(terminated))
        episode_return += reward
        state = next_state
        if terminated or truncated:
            episodes += 1
            last_return, episode_return = episode_return, 0.0
            state, _ = env.reset(seed=config.seed + episodes)
            out_of_time = deadline is not None and time.perf_counter() >= deadline
        if step >= config.learning_starts:
            losses = learner.update(buffer.sample(config.batch_size, rng))
        if step % 1000 == 0:
            run.postfix(ret=last_return, **losses)

        final = run.final_step or out_of_time
        if step % config.eval_every == 0 or final:
            returns = evaluate(learner.actor, spec.env_id, config.eval_episodes, 10_000 + step)
            run.log(
                "eval",
                {
                    "step": step,
                    "return_mean": float(np.mean(returns)),
                    "return_std": float(np.std(returns)),
                    "train_return": last_return,
                },
            )
        if step % config.checkpoint_every == 0 or final:
            counters = {"step": step, "episodes": episodes}
            run.save_checkpoint(
                step, partial(_write_checkpoint, config, learner, buffer, rng, counters)
            )
        if out_of_time and step < config.total_steps:
            run.write(f"SAC {spec.name}: stopped at step {step}, after {minutes:g} min.")
            break
    env.close()
    if out_of_time and step < config.total_steps:  # no expert: the run is not done
        return run.finish({"task": spec.name, "total_steps": config.total_steps, "stopped": True})
    return run.finish(_write_policy_card(config, learner, policy))


def _write_checkpoint(
    config: SACConfig,
    learner: _Learner,
    buffer: ReplayBuffer,
    rng: np.random.Generator,
    counters: dict,
    folder: Path,
) -> None:
    tensors, optimizers = learner.tensors()
    tensors["torch_rng"] = torch.get_rng_state()
    buffer.save(folder / "replay.npz")
    meta = {"config": asdict(config), **counters, "rng": rng.bit_generator.state}
    save_tensors(folder, "learner", tensors, meta | {"optimizers": optimizers})


def _load_checkpoint(
    folder: Path,
    config: SACConfig,
    learner: _Learner,
    buffer: ReplayBuffer,
    rng: np.random.Generator,
) -> tuple[int, int]:
    """Restores what :func:`_write_checkpoint` wrote; returns ``(step, episodes)``."""
    tensors, saved = load_tensors(folder, "learner")
    if saved["step"] > config.total_steps:
        raise ValueError(
            f"{folder} is at step {saved['step']}; pass --total-steps {saved['step']} or more "
            "to resume it."
        )
    learner.load(tensors, saved["optimizers"])
    buffer.load(folder / "replay.npz")
    rng.bit_generator.state = saved["rng"]
    torch.set_rng_state(tensors["torch_rng"])
    return saved["step"], saved["episodes"]


def _write_policy_card(config: SACConfig, learner: _Learner, policy: Path) -> dict:
    """Evaluates the final actor, writes it as ``expert`` and the card; returns the card."""
    spec = get_task(config.task)
    final_returns = evaluate(learner.actor, spec.env_id, max(10, config.eval_episodes), 99_999)
    # The snapshots actually on disk: a run resumed with another total_steps took some at
    # points of its old schedule; the mixed datasets weight exactly these.
    saved_snapshots = sorted(
        int(path.stem.split("_")[1]) for path in policy.glob("snapshot_*.safetensors")
    )
    card = {
        "task": spec.name,
        "total_steps": config.total_steps,
        "learning_starts": config.learning_starts,
        "snapshot_steps": saved_snapshots,
        "expert_return_mean": float(np.mean(final_returns)),
        "expert_return_std": float(np.std(final_returns)),
        "paper_expert_score": spec.expert_score,
        "config": asdict(config),
    }
    save_actor(learner.actor, policy / "expert", {"step": config.total_steps})
    write_json(policy / "card.json", card)
    return card
