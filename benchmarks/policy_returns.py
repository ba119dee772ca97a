r"""The shipped behaviour policies on episode seeds that neither their training nor their
selection used: deterministic returns beside the paper's expert score and its 90 % line.

SAC's evaluations during training reset with seeds ``10_000 + step`` and its final score with
``99_999 + i`` (``s2p_gym/policies/sac.py``); these episodes start at ``--seed`` (7,000,000),
far from both, so a policy cannot have been picked on them.

    python benchmarks/policy_returns.py --json benchmarks/results/policy_returns.json
    python benchmarks/policy_returns.py --tasks cheetah-run \
        --policy runs/sac/cheetah-run/policy/expert
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from s2p_gym.devices import cpu_description
from s2p_gym.io import write_json
from s2p_gym.models.actor_critic import load_actor
from s2p_gym.policies.sac import evaluate
from s2p_gym.tasks import get_task

SHIPPED = Path(__file__).resolve().parents[1] / "s2p_gym" / "policies" / "shipped"
TARGET_SHARE = 0.9
"""The line a behaviour policy is held to: 90 % of the paper's expert score."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="*", help="tasks (default: every shipped policy's)")
    parser.add_argument(
        "--policy", type=Path, help="a policy's path stem instead of the shipped expert (one task)"
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=7_000_000, help="first episode seed")
    parser.add_argument("--json", type=Path, help="where the figures go")
    args = parser.parse_args()
    tasks = args.tasks or sorted(p.name for p in SHIPPED.iterdir() if (p / "expert.json").is_file())
    if args.policy is not None and len(tasks) != 1:
        parser.error("--policy scores one policy: name its task alone with --tasks.")
    rows = {}
    for name in tasks:
        spec = get_task(name)
        stem = args.policy or SHIPPED / name / "expert"
        actor, _ = load_actor(stem)
        returns = evaluate(actor, spec.env_id, args.episodes, args.seed)
        line = None if spec.expert_score is None else TARGET_SHARE * spec.expert_score
        rows[name] = {
            "policy": str(stem),
            "returns": [round(r, 2) for r in returns],
            "mean": float(np.mean(returns)),
            "std": float(np.std(returns)),
            "paper_expert": spec.expert_score,
            "line_90": line,
            "meets_line": None if line is None else bool(np.mean(returns) >= line),
        }
        share = ""
        if spec.expert_score is not None:
            share = f" ({np.mean(returns) / spec.expert_score:.0%} of the paper's)"
        print(
            f"{name:<20} {np.mean(returns):7.1f} +- {np.std(returns):5.1f}{share}; "
            f"90 % line {line if line is None else round(line, 1)}"
        )
    if args.json:
        record = {"episodes": args.episodes, "first_seed": args.seed, "policies": rows}
        write_json(args.json, record | {"cpu": cpu_description()})


if __name__ == "__main__":
    main()
