"""How a finger-spin policy earns its return: the spinner's hinge velocity over an episode.

dm_control's finger-spin pays 1 per simulator step while the hinge turns faster than 15 rad/s
in the negative direction. A policy that keeps the body spinning earns close to 1000; one that
flicks it back and forth earns only while each flick is fast. For each policy folder (as
``s2p-gym export-policy`` writes it) this rolls out the deterministic expert, reports its
return, how often the hinge is past the threshold, the velocity's spread and how often it
crosses the threshold, and plots the first steps of each.

The recorded figures compare the 60k policy shipped before and the 200k candidate (both in
git history, ``s2p_gym/policies/shipped/finger-spin`` and ``datasets/candidates/finger-spin``
of commit cef2f5d, checked out as ``before_60k`` and ``before_200k``) with the 500k one:

python benchmarks/finger_spin_diagnosis.py before_60k before_200k \
    s2p_gym/policies/shipped/finger-spin --json benchmarks/results/finger_spin_diagnosis.json \
    --plot docs/images/finger_spin_hinge_velocity.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

SPIN_VELOCITY = 15.0  # rad/s, dm_control.suite.finger's reward threshold
PLOTTED_STEPS = 150


def rollout(folder: Path, episodes: int) -> dict:
    """Deterministic episodes of ``folder``'s expert: returns and hinge velocities."""
    import gymnasium as gym

    import s2p_gym  # noqa: F401  (registers the envs)
    from s2p_gym.models.actor_critic import load_actor

    actor, _ = load_actor(folder / "expert")
    env = gym.make("S2P/FingerSpin-v0", obs_type="state")
    returns, velocities = [], []
    for seed in range(episodes):
        state, _ = env.reset(seed=seed)
        done, episode_return, velocity = False, 0.0, []
        while not done:
            state, reward, terminated, truncated, _ = env.step(actor.act(state, True))
            episode_return += reward
            velocity.append(float(env.unwrapped.physics.hinge_velocity()))
            done = terminated or truncated
        returns.append(episode_return)
        velocities.append(velocity)
    env.close()
    card = json.loads((folder / "card.json").read_text())
    every = np.concatenate(velocities)
    fast = every < -SPIN_VELOCITY
    return {
        "policy_steps": card["total_steps"],
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "share_past_threshold": float(fast.mean()),
        "velocity_p10_p50_p90": [float(v) for v in np.percentile(every, [10, 50, 90])],
        "threshold_crossings_per_episode": float(np.sum(np.diff(fast.astype(int)) != 0)) / episodes,
        "first_episode_velocity": velocities[0],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--json", default=None)
    parser.add_argument("--plot", default=None)
    args = parser.parse_args()
    reports = {str(folder): rollout(folder, args.episodes) for folder in args.folders}
    for folder, report in reports.items():
        low, median, high = report["velocity_p10_p50_p90"]
        print(
            f"{folder} ({report['policy_steps']} steps): return {report['return_mean']:.1f} "
            f"+- {report['return_std']:.1f}; past -{SPIN_VELOCITY:.0f} rad/s "
            f"{100 * report['share_past_threshold']:.0f} % of steps; velocity p10/p50/p90 "
            f"{low:.1f} / {median:.1f} / {high:.1f}; "
            f"{report['threshold_crossings_per_episode']:.0f} crossings per episode"
        )
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"episodes": args.episodes, "policies": reports}, handle, indent=2)
    if args.plot:
        from s2p_gym.plot import Series, line_plot

        steps = list(range(PLOTTED_STEPS))
        series = [
            Series(
                f"{report['policy_steps'] // 1000}k steps",
                steps,
                report["first_episode_velocity"][:PLOTTED_STEPS],
                reference=-SPIN_VELOCITY if index == 0 else None,
            )
            for index, report in enumerate(reports.values())
        ]
        line_plot(
            args.plot,
            series,
            title="finger-spin: hinge velocity, first episode (dashed: the reward's -15 rad/s)",
            xlabel="policy step (2 simulator steps each)",
            ylabel="hinge velocity (rad/s)",
        )


if __name__ == "__main__":
    main()
