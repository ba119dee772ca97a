#!/usr/bin/env bash
# Reproduces the behaviour policies shipped in datasets/policies/<task>/ (state-based SAC,
# one CPU thread each). Steps follow the paper's mixed recipe where the CPU budget allowed it
# (paper: 500k for cheetah and finger, 100k for the others); datasets/README.md lists what was
# actually run and the expert returns reached.
#
#   bash datasets/train_policies.sh reacher-easy        # one task
#   bash datasets/train_policies.sh                     # every task below, one after another
set -euo pipefail
cd "$(dirname "$0")/.."

declare -A STEPS=(
  [reacher-easy]=100000
  [cartpole-swingup]=100000
  [ball-in-cup-catch]=100000
  [walker-walk]=100000
  [walker-run]=100000
  [cheetah-run]=120000
  [finger-spin]=500000
)

for task in "${@:-${!STEPS[@]}}"; do
  s2p-gym train sac --task "$task" --total-steps "${STEPS[$task]}" --out "runs/sac/$task"
  s2p-gym export-policy "runs/sac/$task" "datasets/policies/$task" --force
done
