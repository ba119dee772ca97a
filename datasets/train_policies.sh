#!/usr/bin/env bash
# Reproduces the behaviour policies shipped in datasets/policies/<task>/ (state-based SAC,
# one CPU thread each, about 20 min per 100k steps on a free core). The steps are what the
# shipped policies were trained with on a 2-core CPU budget; the paper's mixed recipe is 500k
# for cheetah and finger and 100k for the others: raise them when you can (expert returns and
# the shortfalls are in datasets/README.md).
#
#   bash datasets/train_policies.sh reacher-easy        # one task
#   bash datasets/train_policies.sh                     # every task below, one after another
set -euo pipefail
cd "$(dirname "$0")/.."

declare -A STEPS=(
  [reacher-easy]=100000
  [cartpole-swingup]=50000
  [ball-in-cup-catch]=60000
  [walker-walk]=60000
  [walker-run]=40000
  [cheetah-run]=120000
  [finger-spin]=60000
)

for task in "${@:-${!STEPS[@]}}"; do
  s2p-gym train sac --task "$task" --total-steps "${STEPS[$task]}" --out "runs/sac/$task"
  s2p-gym export-policy "runs/sac/$task" "datasets/policies/$task" --force
done
