#!/usr/bin/env bash
# Trains the behaviour policies of the expert and mixed datasets (state-based SAC, one CPU
# thread each) and exports them, float16, into the package: s2p_gym/policies/shipped/<task>/.
# STEPS are the budgets of the shipped policies; the paper's mixed recipe is 500k for cheetah
# and finger and 100k for the others (datasets/README.md). SCHEDULE names a longer run whose
# snapshot schedule a policy kept because it was stopped early (walker-walk: 410k of 500k).
#
#   bash datasets/train_policies.sh reacher-easy        # one task
#   bash datasets/train_policies.sh                     # every task below, one after another
set -euo pipefail
cd "$(dirname "$0")/.."

declare -A STEPS=(
  [reacher-easy]=100000
  [cartpole-swingup]=100000
  [ball-in-cup-catch]=60000
  [walker-walk]=410000
  [walker-run]=100000
  [cheetah-run]=500000
  [finger-spin]=500000
)

declare -A SCHEDULE=(
  [walker-walk]=500000
)

for task in "${@:-${!STEPS[@]}}"; do
  schedule=()
  [ -n "${SCHEDULE[$task]:-}" ] && schedule=(--snapshot-schedule-steps "${SCHEDULE[$task]}")
  s2p-gym train sac --task "$task" --total-steps "${STEPS[$task]}" --out "runs/sac/$task" \
    "${schedule[@]}"
  destination="s2p_gym/policies/shipped/$task"
  s2p-gym export-policy "runs/sac/$task" "$destination" --force
  cp "runs/sac/$task/eval.csv" "$destination/eval.csv"  # the learning curve, beside the card
done
