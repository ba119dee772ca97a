"""The dynamics ensemble's one-step error on imagined transitions, against MuJoCo's.

An ``augment --oracle-dynamics`` dataset holds the rollout policy's transitions from the real
data's states with MuJoCo's true next states and rewards. Here the ensemble predicts the same
transitions (one random member each, as the augmentation draws them), and per state component
its mean absolute error is set beside the size of the true step, both in the real states'
standard deviations; the reward's error and the penalty's uncertainty beside the true reward.
It says whether the ensemble's states or the penalty on its rewards is what an offline learner
takes from the imagined half (docs/results/offline-rl.md).

python benchmarks/dynamics_error.py \
    --dataset s2p/cartpole-swingup-random-states-oracle-dynamics-v0 \
    --json benchmarks/results/table1/diagnosis/cartpole-swingup-random_dynamics_error.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from s2p_gym.data.loader import load_offline_data
from s2p_gym.models.dynamics import UNCERTAINTY_TYPES, DynamicsEnsemble
from s2p_gym.tasks import TASKS
from s2p_gym.zoo import folder_or_entry


def task_of(dataset_id: str) -> str:
    """The task an augmented dataset's id starts with (its name is the user's choice)."""
    name = dataset_id.removeprefix("s2p/")
    for task in sorted(TASKS, key=len, reverse=True):
        if name.startswith(f"{task}-"):
            return task
    raise SystemExit(f"{dataset_id} names none of the tasks {', '.join(TASKS)}.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", required=True, help="an augment --oracle-dynamics dataset")
    parser.add_argument("--dynamics", help="the ensemble's folder; unset: the zoo's")
    parser.add_argument("--seed", type=int, default=0, help="draws the members")
    parser.add_argument("--json", type=Path, help="write the figures here too")
    args = parser.parse_args()
    task = task_of(args.dataset)
    data = load_offline_data(args.dataset, progress=False, with_frames=False)
    if data.synthetic is None or not data.synthetic.any():
        raise SystemExit(f"{args.dataset} holds no imagined transitions.")
    imagined = np.flatnonzero(data.synthetic)
    frames, next_frames = data.obs_index[imagined], data.obs_index[imagined] + 1
    real_frames = np.setdiff1d(np.arange(len(data.states)), next_frames)
    scale = np.maximum(data.states[real_frames].std(0), 1e-8)
    dynamics = folder_or_entry(args.dynamics, task, "--dynamics")
    ensemble = DynamicsEnsemble.load(dynamics)
    states, true_next = data.states[frames], data.states[next_frames]
    prediction = ensemble.predict(states, data.actions[imagined], np.random.default_rng(args.seed))
    state_error = np.abs(prediction.next_state - true_next) / scale
    reward_error = np.abs(prediction.reward - data.rewards[imagined])
    record = {
        "dataset": args.dataset,
        "dynamics": str(dynamics),
        "transitions": len(imagined),
        "state_error": state_error.mean(0).tolist(),
        "state_error_p99": np.quantile(state_error, 0.99, 0).tolist(),
        "true_step": (np.abs(true_next - states).mean(0) / scale).tolist(),
        "reward_error": float(reward_error.mean()),
        "reward_error_p99": float(np.quantile(reward_error, 0.99)),
        "true_reward": float(data.rewards[imagined].mean()),
        "predicted_reward": float(prediction.reward.mean()),
        "true_reward_range": [
            float(data.rewards[imagined].min()),
            float(data.rewards[imagined].max()),
        ],
        "predicted_reward_range": [float(prediction.reward.min()), float(prediction.reward.max())],
        "uncertainty": {
            kind: float(prediction.uncertainty[kind].mean()) for kind in UNCERTAINTY_TYPES
        },
    }
    print("per state component, in real-state stds:")
    print("  ensemble's error:", np.round(record["state_error"], 3))
    print("  its 99th centile:", np.round(record["state_error_p99"], 3))
    print("  true step:       ", np.round(record["true_step"], 3))
    print(
        f"reward: true {record['true_reward']:.3f}, predicted {record['predicted_reward']:.3f}, "
        f"mean absolute error {record['reward_error']:.3f} (99th centile "
        f"{record['reward_error_p99']:.3f}); range true {record['true_reward_range']}, "
        f"predicted {record['predicted_reward_range']}; uncertainty "
        + ", ".join(f"{kind} {value:.3f}" for kind, value in record["uncertainty"].items())
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
