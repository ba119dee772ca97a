"""SAC's cost per step on one core: the gradient update and the environment step, apart.

With ``--reference SRC`` (the ``s2p_gym`` source of another commit, e.g. from ``git archive``)
the same measurement also runs on that code, alternating, so before and after share the
machine's state; both report a checksum of the weights after the timed updates, which tells
whether a speed-up changed the arithmetic.

    git archive COMMIT s2p_gym | tar -x -C /tmp/before
    python benchmarks/sac_throughput.py --task finger-spin --reference /tmp/before \
        --json benchmarks/results/sac_throughput.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from s2p_gym.devices import cpu_description

BATCH = 256


def measure(task: str, updates: int, env_steps: int) -> dict:
    """Updates/s on a replay buffer of random transitions, and policy + env steps/s."""
    import gymnasium as gym
    import numpy as np
    import torch

    from s2p_gym.policies.sac import ReplayBuffer, SACConfig, _Learner
    from s2p_gym.tasks import get_task

    torch.set_num_threads(1)
    torch.manual_seed(0)
    env = gym.make(get_task(task).env_id, obs_type="state")
    state_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    learner = _Learner(SACConfig(task=task), state_dim, action_dim)
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(10_000, state_dim, action_dim)
    for _ in range(10_000):
        buffer.add(
            rng.standard_normal(state_dim), rng.uniform(-1, 1, action_dim), rng.random(),
            rng.standard_normal(state_dim), False,
        )  # fmt: skip
    batches = [buffer.sample(BATCH, rng) for _ in range(updates + 20)]
    for batch in batches[:20]:  # warm-up: allocator and oneDNN kernel choice
        learner.update(batch)
    start = time.perf_counter()
    for batch in batches[20:]:
        learner.update(batch)
    update_s = time.perf_counter() - start
    digest = hashlib.sha256()
    for parameter in learner.actor.parameters():
        digest.update(parameter.detach().numpy().tobytes())

    state, _ = env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(env_steps):
        state, _, terminated, truncated, _ = env.step(learner.actor.act(state))
        if terminated or truncated:
            state, _ = env.reset()
    env_s = time.perf_counter() - start
    return {
        "updates_per_s": round(updates / update_s, 1),
        "env_steps_per_s": round(env_steps / env_s, 1),
        "loop_steps_per_s": round(1 / (update_s / updates + env_s / env_steps), 1),
        "actor_checksum": digest.hexdigest()[:16],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="finger-spin")
    parser.add_argument("--updates", type=int, default=2000)
    parser.add_argument("--env-steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--reference", type=Path, help="s2p_gym source to compare against")
    parser.add_argument("--json", type=Path, help="where the figures go")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:  # one measurement, in the code on this process's path
        print(json.dumps(measure(args.task, args.updates, args.env_steps)))
        return
    sources = {"this checkout": None}
    if args.reference:
        sources = {"reference": args.reference.resolve(), **sources}
    rows: dict[str, list[dict]] = {label: [] for label in sources}
    child = [sys.executable, __file__, "--child", "--task", args.task]
    child += ["--updates", str(args.updates), "--env-steps", str(args.env_steps)]
    for _ in range(args.repeats):
        for label, source in sources.items():
            env = {**os.environ, "OMP_NUM_THREADS": "1"}
            if source is not None:
                env["PYTHONPATH"] = f"{source}{os.pathsep}{env.get('PYTHONPATH', '')}"
            result = subprocess.run(child, env=env, capture_output=True, text=True, check=True)
            rows[label].append(json.loads(result.stdout.strip().splitlines()[-1]))
            print(label, rows[label][-1], flush=True)
    summary = {
        label: {
            key: max(run[key] for run in runs) if key != "actor_checksum" else runs[0][key]
            for key in runs[0]
        }
        for label, runs in rows.items()
    }
    record = {"task": args.task, "batch_size": BATCH, "best_of": args.repeats}
    record |= {"summary": summary, "runs": rows, "cpu": cpu_description()}
    print(json.dumps(record["summary"], indent=2))
    if args.json:
        from s2p_gym.io import write_json

        write_json(args.json, record)


if __name__ == "__main__":
    main()
