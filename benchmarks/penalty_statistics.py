"""Raw reward against the uncertainty penalty ``lambda * u`` of imagined transitions.

For start states and actions drawn as the augmentation draws them (dataset states, the rollout
policy's actions), the dynamics ensemble's one-step predictions give the raw reward and, per
uncertainty type (paper, section 3.2 and the uncertainty ablation of its appendix), ``u`` and
``lambda * u``. The breakdown names which predicted outputs (state deltas, reward; in the
ensemble's normalised target space) make the largest member's std vector long, which is what
``max_var`` measures.

python benchmarks/penalty_statistics.py --dataset s2p/reacher-easy-random \
    --policy runs/eta/reacher-easy-random --json benchmarks/results/penalty/reacher.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from s2p_gym.augment import rollout_policy
from s2p_gym.data.loader import load_offline_data
from s2p_gym.models.dynamics import UNCERTAINTY_TYPES, DynamicsEnsemble, uncertainties
from s2p_gym.offline.experiment import parse_dataset
from s2p_gym.tasks import get_task
from s2p_gym.zoo import folder_or_entry


def summary(values: np.ndarray) -> dict[str, float]:
    return {
        "mean": float(values.mean()),
        "std": float(values.std()),
        "p10": float(np.quantile(values, 0.1)),
        "p50": float(np.quantile(values, 0.5)),
        "p90": float(np.quantile(values, 0.9)),
        "max": float(values.max()),
    }


def elite_statistics(model, data, picked, mean, log_std, count: int) -> dict:
    """The members' one-step error on the sampled transitions, with the data's own actions
    (normalised targets), and the uncertainty of ``mean, log_std`` over the ``count`` best."""
    states = torch.as_tensor(data.states[data.obs_index[picked]])
    next_states = torch.as_tensor(data.states[data.obs_index[picked] + 1])
    rewards = torch.as_tensor(data.rewards[picked])
    target = model.normalise_targets(states, next_states, rewards)
    with torch.inference_mode():
        predicted, _ = model(states, torch.as_tensor(data.actions[picked]))
    error = ((predicted - target) ** 2).mean(dim=(1, 2))  # (N,)
    best = torch.argsort(error)[:count]
    u = uncertainties(mean[best], log_std[best])
    return {
        "member_mse": error.round(decimals=4).tolist(),
        "members": sorted(best.tolist()),
        "u": {kind: values.numpy() for kind, values in u.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--dynamics", default=None, help="unset: the zoo's ensemble of the task")
    parser.add_argument(
        "--policy",
        default="random",
        help="random, an eta run folder, or data: the dataset's own actions, where the raw "
        "reward is also scored against the recorded one (its mean absolute error)",
    )
    parser.add_argument("--samples", type=int, default=5000)
    parser.add_argument(
        "--reward",
        choices=("model", "next-state"),
        default="model",
        help="the raw reward: the ensemble's reward head, or the task's reward of the "
        "predicted next state (augment --reward next-state)",
    )
    parser.add_argument(
        "--elites",
        type=int,
        default=None,
        help="also u over the K members with the lowest one-step error on the sampled "
        "transitions (MOPO keeps 5 of 7 for sampling; the uncertainty takes all)",
    )
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)

    task, _ = parse_dataset(args.dataset)
    penalty = get_task(task).uncertainty_penalty
    data = load_offline_data(args.dataset, progress=False)
    model = DynamicsEnsemble.load(folder_or_entry(args.dynamics, task, "--dynamics"))
    rng = np.random.default_rng(0)
    picked = rng.choice(len(data.actions), min(args.samples, len(data.actions)), replace=False)
    states = data.states[data.obs_index[picked]]
    if args.policy == "data":
        actions = data.actions[picked]
    else:
        actions = rollout_policy(args.policy, data.actions.shape[1])(states, rng)
    prediction = model.predict(states, actions, generator=torch.Generator().manual_seed(0))
    raw_reward = prediction.reward
    if args.reward == "next-state":
        raw_reward = get_task(task).next_state_reward_function()(prediction.next_state, states)
    with torch.inference_mode():
        mean, log_std = model(torch.as_tensor(states), torch.as_tensor(actions))
    largest = log_std.exp().amax(dim=0).numpy()  # (B, ns + 1): the widest member, per output
    outputs = [f"state[{i}]" for i in range(states.shape[1])] + ["reward"]
    report = {
        "dataset": args.dataset,
        "policy": args.policy,
        "samples": len(picked),
        "penalty": penalty,
        "dataset_reward": summary(data.rewards),
        "reward_source": args.reward,
        "raw_reward": summary(np.asarray(raw_reward)),
        "lambda_u": {
            kind: summary(penalty * prediction.uncertainty[kind]) for kind in UNCERTAINTY_TYPES
        },
        "widest_member_std": dict(zip(outputs, largest.mean(0).round(4).tolist(), strict=True)),
    }
    if args.policy == "data":
        recorded = data.rewards[picked]
        report["recorded_reward_mean"] = float(recorded.mean())
        report["raw_reward_mae"] = float(np.abs(np.asarray(raw_reward) - recorded).mean())
        report["always_zero_mae"] = float(np.abs(recorded).mean())
    spread = (mean - mean.mean(dim=0, keepdim=True)).abs().amax(dim=0).numpy()
    report["ens_var_spread"] = dict(zip(outputs, spread.mean(0).round(4).tolist(), strict=True))
    if args.elites:
        report["elites"] = elite_statistics(model, data, picked, mean, log_std, args.elites)
        report["elites"]["lambda_u"] = {
            kind: summary(penalty * values) for kind, values in report["elites"].pop("u").items()
        }
    print(json.dumps(report, indent=2))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
