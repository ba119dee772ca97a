#!/usr/bin/env bash
# Trains the behaviour policies of the expert and mixed datasets (state-based SAC, one CPU
# thread each) and exports them, float16, into the package: s2p_gym/policies/shipped/<task>/.
# STEPS are the budgets of the shipped policies; the paper's mixed recipe is 500k for cheetah
# and finger and 100k for the others (datasets/README.md). SCHEDULE names a longer run whose
# snapshot schedule a policy kept because it was stopped early (walker-walk: 410k of 500k).
#
#   bash datasets/train_policies.sh reacher-easy        # one task
#   bash datasets/train_policies.sh                     # every task below, one after another
#   MINUTES=150 SAC_RUNS=/persistent/sac STEPS_OVERRIDE=1000000 \
#       bash datasets/train_policies.sh cheetah-run     # a run longer than one sitting
#
# A run longer than a sitting is a campaign: MINUTES stops it at a checkpoint, the same command
# resumes it bit for bit (networks, optimisers, replay buffer, RNGs), SAC_RUNS keeps its folder
# (runs/sac/<task> by default) wherever it survives the machine, and after every sitting the
# curve so far is copied to benchmarks/results/sac/<task>_eval.csv (commit it). A run is
# exported into the package only once it has all its steps.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${SAC_RUNS:-runs/sac}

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
  steps=${STEPS_OVERRIDE:-${STEPS[$task]}} run=$runs/$task flags=()
  [ -n "${SCHEDULE[$task]:-}" ] && flags+=(--snapshot-schedule-steps "${SCHEDULE[$task]}")
  [ -d "$run/checkpoints" ] && flags+=(--resume)
  [ -n "${MINUTES:-}" ] && flags+=(--max-minutes "$MINUTES")
  s2p-gym train sac --task "$task" --total-steps "$steps" --out "$run" "${flags[@]}"
  mkdir -p benchmarks/results/sac
  cp "$run/eval.csv" "benchmarks/results/sac/${task}_eval.csv"  # the curve so far
  python -c "import json, sys
sys.exit(json.load(open(sys.argv[1]))['steps'] < int(sys.argv[2]))" "$run/summary.json" "$steps" ||
    { echo "$task: stopped at a checkpoint; run the same command to resume" && continue; }
  destination="s2p_gym/policies/shipped/$task"
  s2p-gym export-policy "$run" "$destination" --force
  cp "$run/eval.csv" "$destination/eval.csv"  # the learning curve, beside the card
done
