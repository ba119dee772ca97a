"""Turn an s2p dataset (or a real + S2P mix) into a d3rlpy 2.x dataset, fit d3rlpy's IQL and
score it with d3rlpy's own evaluator.

    pip install 'd3rlpy>=2,<3'
    python examples/export_d3rlpy.py --dataset s2p/reacher-easy-random --fit-steps 1000
    python examples/export_d3rlpy.py --augmented s2p/reacher-easy-random-s2p --fit-steps 1000

Observations are the frame stacks s2p-gym samples (``(3k, H, W)`` uint8); every transition
survives the conversion, the final observation of each truncated episode included
(:func:`s2p_gym.offline.adapters.d3rlpy_arrays` explains how). With ``--augmented`` the
batches mix real and imagined transitions at ``--real-fraction`` (d3rlpy's
``MixedReplayBuffer``). The evaluation env is :func:`s2p_gym.envs.wrappers.make_stacked`, whose
observations are those stacks.
"""

from __future__ import annotations

import argparse

import s2p_gym  # noqa: F401  (resolves version-less dataset ids)
from s2p_gym.data.build import task_of_dataset
from s2p_gym.data.loader import load_offline_data
from s2p_gym.data.mixing import MixedSampler
from s2p_gym.envs.wrappers import make_stacked
from s2p_gym.offline.adapters import to_d3rlpy

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--dataset", default="s2p/reacher-easy-random")
parser.add_argument("--augmented", default=None, help="an -s2p dataset to mix in")
parser.add_argument("--real-fraction", type=float, default=0.5, help="f of the mix")
parser.add_argument("--frame-stack", type=int, default=3)
parser.add_argument("--fit-steps", type=int, default=0, help="train d3rlpy's IQL this long")
parser.add_argument("--eval-episodes", type=int, default=5)
parser.add_argument("--device", default="cpu", help="e.g. cuda:0")
args = parser.parse_args()

real = load_offline_data(args.dataset)
source = real
if args.augmented:
    source = MixedSampler(real, load_offline_data(args.augmented), args.real_fraction)
dataset = to_d3rlpy(source, args.frame_stack)
print(f"{dataset.transition_count} transitions in {len(dataset.episodes)} episodes")

if args.fit_steps:
    import d3rlpy

    iql = d3rlpy.algos.IQLConfig(
        observation_scaler=d3rlpy.preprocessing.PixelObservationScaler(),  # uint8 -> [0, 1]
        batch_size=128,
        actor_learning_rate=1e-4,
        critic_learning_rate=3e-4,
    ).create(device=args.device)
    iql.fit(dataset, n_steps=args.fit_steps, n_steps_per_epoch=min(1000, args.fit_steps))
    task = task_of_dataset(args.dataset)
    env = make_stacked(task.env_id, args.frame_stack, image_size=int(real.frames_chw.shape[-1]))
    score = d3rlpy.metrics.evaluate_qlearning_with_environment(
        iql, env, n_trials=args.eval_episodes
    )
    print(f"mean return over {args.eval_episodes} episodes of {task.env_id}: {score:.1f}")
