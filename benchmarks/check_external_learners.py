"""Checks that external learners consume s2p data and envs with no glue of their own.

Stages (each prints what it measured; benchmarks/results/external_learners.md records a run):

- ``prepare``: builds a small real dataset and an S2P-augmented one (untrained tiny models:
  the plumbing is checked, not the pictures) into ``--root``;
- ``torchrl``: torchrl's own Minari reader on the real dataset, then :func:`to_torchrl` of the
  real data and of a real + imagined mix, a few updates of torchrl's ``IQLLoss`` on its
  batches, and torchrl's ``GymWrapper`` on a :func:`make_stacked` env;
- ``npz``: a mixed ``.npz`` and the CORL-style learner of ``examples/train_npz_bc.py`` on it;
- ``d3rlpy``: :func:`to_d3rlpy` of the real data (transitions compared with the loader's) and
  of the mix (d3rlpy's ``MixedReplayBuffer``), d3rlpy's IQL fitted on the mix and scored by
  d3rlpy's own evaluator on a stacked env. d3rlpy 2.8.1 pins gymnasium 1.0.0, so this stage
  runs in a venv of its own (the commands are in the results file).

    python benchmarks/check_external_learners.py prepare --root /tmp/s2p-external
    python benchmarks/check_external_learners.py torchrl --root /tmp/s2p-external
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REAL, AUGMENTED = "s2p/reacher-easy-random", "s2p/reacher-easy-random-s2p"
SIZE, REAL_FRACTION = 64, 0.5


def load(name: str):
    from s2p_gym.data.loader import load_offline_data

    return load_offline_data(name, progress=False)


def mixed_sampler():
    from s2p_gym.data.mixing import MixedSampler

    return MixedSampler(load(REAL), load(AUGMENTED), real_fraction=REAL_FRACTION)


def prepare(root: Path, steps: int) -> None:
    import torch

    from s2p_gym.augment import AugmentConfig, augment
    from s2p_gym.data.build import BuildConfig, build_dataset
    from s2p_gym.models.dynamics import DynamicsEnsemble, EnsembleConfig
    from s2p_gym.models.generator import GeneratorConfig, S2PGenerator

    build_dataset(BuildConfig(name="reacher-easy-random", steps=steps, image_size=SIZE))
    torch.manual_seed(0)
    generator = S2PGenerator(
        GeneratorConfig(state_dim=6, image_size=SIZE, w_dim=16, mapping_layers=2,
                        base_channels=4, max_channels=16, mat_hidden=4)
    )  # fmt: skip
    DynamicsEnsemble(EnsembleConfig(state_dim=6, action_dim=2, members=3, hidden=32)).save(
        root / "dynamics"
    )
    generator.save(root / "generator")
    card = augment(
        AugmentConfig(dataset=REAL, generator=str(root / "generator"),
                      dynamics=str(root / "dynamics"), horizon=5, transitions=steps // 2,
                      batch_size=64, device="cpu")
    )  # fmt: skip
    augmented = load(AUGMENTED)
    print(f"real: {len(load(REAL))} transitions; augmented: {len(augmented)} rows, "
          f"{int(augmented.synthetic.sum())} imagined ({card['rollouts']} rollouts)")  # fmt: skip


def torchrl_reader(root: Path) -> None:
    """torchrl's own reader, to record whether it still zeroes the data."""
    import torchrl
    from torchrl.data.datasets import MinariExperienceReplay

    with tempfile.TemporaryDirectory() as cache:
        try:
            buffer = MinariExperienceReplay(
                f"{REAL}-v0", batch_size=8, root=cache, load_from_local_minari=True
            )
            pixels = buffer[:]["observation", "pixels"]
            zero = bool((pixels == 0).all())
            print(f"torchrl {torchrl.__version__} MinariExperienceReplay: {len(buffer)} rows, "
                  f"pixel sum {int(pixels.sum())}, all zero: {zero}")  # fmt: skip
        except Exception as error:  # recorded, not fatal: the adapter does not use it
            print(f"torchrl {torchrl.__version__} MinariExperienceReplay failed: {error!r}")
    frames = load(REAL).frames_chw
    print(f"loader on the same dataset: pixel sum {int(frames.sum())}")


def torchrl_iql(buffer, updates: int) -> None:
    import torch
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn
    from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import IQLLoss

    class Net(nn.Module):
        """A conv encoder of the uint8 stack, its features joined with the action if given."""

        def __init__(self, out: int, tail: nn.Module | None = None) -> None:
            super().__init__()
            self.conv = nn.Sequential(nn.Conv2d(9, 16, 4, 4), nn.ReLU(), nn.Flatten())
            self.head = nn.Sequential(nn.LazyLinear(64), nn.ReLU(), nn.Linear(64, out))
            self.tail = tail or nn.Identity()

        def forward(self, observation, action=None):
            features = self.conv(observation.float() / 255.0)
            if action is not None:
                features = torch.cat([features, action], -1)
            return self.tail(self.head(features))

    actor_net = TensorDictModule(
        Net(4, NormalParamExtractor()), in_keys=["observation"], out_keys=["loc", "scale"]
    )
    actor = ProbabilisticActor(actor_net, in_keys=["loc", "scale"], distribution_class=TanhNormal)
    qvalue = ValueOperator(Net(1), in_keys=["observation", "action"])
    value = ValueOperator(Net(1), in_keys=["observation"])
    batch = buffer.sample()
    for module in (actor, qvalue, value):
        module(batch.clone())  # sizes the lazy layers
    loss = IQLLoss(actor, qvalue, value_network=value)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)
    for update in range(1, updates + 1):
        losses = loss(buffer.sample())
        total = sum(value for key, value in losses.items() if key.startswith("loss_"))
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        if update in (1, updates):
            print(f"torchrl IQLLoss update {update}: " + ", ".join(
                f"{key} {value.item():.4f}" for key, value in losses.items()
                if key.startswith("loss_")))  # fmt: skip


def torchrl_stage(root: Path, updates: int) -> None:
    import torch
    from torchrl.envs import GymWrapper

    from s2p_gym.envs.wrappers import make_stacked
    from s2p_gym.offline.adapters import to_torchrl

    torch.set_num_threads(1)
    torchrl_reader(root)
    real = load(REAL)
    buffer = to_torchrl(real, batch_size=256)
    batch = buffer.sample()
    expected = real.batch(batch["row"].numpy())
    same = np.array_equal(batch["observation"].numpy(), expected["pixels"]) and np.array_equal(
        batch["next", "observation"].numpy(), expected["next_pixels"]
    )
    print(f"to_torchrl(real): {len(buffer)} transitions, batch equals the loader's: {same}")
    mixed = to_torchrl(mixed_sampler(), batch_size=256)
    start = time.perf_counter()
    shares = [1 - mixed.sample()["synthetic"].float().mean().item() for _ in range(50)]
    rate = 50 / (time.perf_counter() - start)
    share, spread = np.mean(shares), np.std(shares)
    print(f"to_torchrl(mix, f={REAL_FRACTION}): {len(mixed)} rows; real share over 50 batches "
          f"of 256: {share:.4f} (sd {spread:.4f}); {rate:.1f} batches/s")  # fmt: skip
    torchrl_iql(mixed, updates)
    env = GymWrapper(make_stacked("S2P/ReacherEasy-v0", image_size=SIZE))
    rollout = env.rollout(5)
    observation = rollout["observation"]
    print(f"torchrl GymWrapper(make_stacked): rollout observation {tuple(observation.shape)} "
          f"{observation.dtype}")  # fmt: skip
    env.close()


def npz_stage(root: Path, steps: int) -> None:
    from s2p_gym.offline.adapters import load_npz, to_npz

    path = to_npz(mixed_sampler(), root / "mixed.npz", num_samples=4096, overwrite=True)
    flags = load_npz(path)["synthetic"]
    print(f"to_npz(mix): {len(flags)} rows, real share {1 - flags.mean():.4f}, "
          f"{path.stat().st_size / 2**20:.0f} MiB")  # fmt: skip
    example = Path(__file__).resolve().parents[1] / "examples" / "train_npz_bc.py"
    command = [sys.executable, str(example), "--npz", str(path), "--steps", str(steps)]
    print("$ python examples/train_npz_bc.py --npz mixed.npz --steps", steps)
    subprocess.run(command, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})


def d3rlpy_stage(root: Path, steps: int, episodes: int) -> None:
    import d3rlpy

    from s2p_gym.envs.wrappers import make_stacked
    from s2p_gym.offline.adapters import to_d3rlpy

    real = load(REAL)
    dataset = to_d3rlpy(real)
    observations = np.concatenate([e.observations[: e.transition_count] for e in dataset.episodes])
    same = np.array_equal(observations, real.batch(np.arange(len(real)))["pixels"])
    print(f"d3rlpy {d3rlpy.__version__} to_d3rlpy(real): {dataset.transition_count} transitions "
          f"(loader: {len(real)}), observations equal the loader's: {same}")  # fmt: skip
    mixed = to_d3rlpy(mixed_sampler())
    print(f"to_d3rlpy(mix): {type(mixed).__name__}, {mixed.transition_count} transitions, "
          f"secondary (imagined) {mixed.secondary_replay_buffer.transition_count}")  # fmt: skip
    d3rlpy.seed(0)
    iql = d3rlpy.algos.IQLConfig(
        observation_scaler=d3rlpy.preprocessing.PixelObservationScaler(), batch_size=64
    ).create(device="cpu")
    start = time.perf_counter()
    iql.fit(mixed, n_steps=steps, n_steps_per_epoch=steps, show_progress=False,
            save_interval=10**9, logger_adapter=d3rlpy.logging.NoopAdapterFactory())  # fmt: skip
    elapsed = time.perf_counter() - start
    env = make_stacked("S2P/ReacherEasy-v0", image_size=SIZE)
    score = d3rlpy.metrics.evaluate_qlearning_with_environment(iql, env, n_trials=episodes)
    print(f"d3rlpy IQL: {steps} steps on the mix in {elapsed:.0f} s; "
          f"evaluate_qlearning_with_environment on make_stacked: return {score:.1f} "
          f"over {episodes} episode(s), observation space {env.observation_space}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stage", choices=("prepare", "torchrl", "npz", "d3rlpy"))
    parser.add_argument("--root", type=Path, default=Path("/tmp/s2p-external"))
    parser.add_argument("--steps", type=int, default=2000, help="prepare: real steps")
    parser.add_argument("--updates", type=int, default=100, help="learner updates")
    parser.add_argument("--episodes", type=int, default=1, help="d3rlpy evaluation episodes")
    args = parser.parse_args()
    args.root.mkdir(parents=True, exist_ok=True)
    os.environ["MINARI_DATASETS_PATH"] = str(args.root / "minari")
    import s2p_gym  # noqa: F401  (after MINARI_DATASETS_PATH: resolves version-less ids)

    if args.stage == "prepare":
        prepare(args.root, args.steps)
    elif args.stage == "torchrl":
        torchrl_stage(args.root, args.updates)
    elif args.stage == "npz":
        npz_stage(args.root, args.updates)
    else:
        d3rlpy_stage(args.root, args.updates, args.episodes)


if __name__ == "__main__":
    main()
