#!/usr/bin/env bash
# The bounded comparison of docs/results/generator.md ("Body maps"): the paper's architecture
# with its best recipe against body maps, each trained for the same minutes on one thread,
# then scored on 5 held-out episodes (full frame and body region).
#
#   bash benchmarks/generator_body_maps.sh OUT [MINUTES]
#
# Runs two arms at a time (one per core); datasets are built on first use.
set -euo pipefail
out=${1:?usage: generator_body_maps.sh OUT [MINUTES]}
minutes=${2:-35}
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=1
S2P="python -m s2p_gym"
L2="--adversarial-weight 0 --l1-weight 0 --l2-weight 10"
BODY="--pose-maps --image-encoder --image-skips"
mkdir -p "$out"

arm() {  # arm NAME DATASET MINUTES FLAGS...
  local name=$1 dataset=$2 budget=$3
  shift 3
  $S2P train generator --dataset "$dataset" --out "$out/runs/$name" --steps 100000 \
    --max-minutes "$budget" --checkpoint-every 300 --sample-every 300 \
    --holdout-eval-episodes 2 --threads 1 "$@"
  $S2P evaluate generator --checkpoint "$out/runs/$name" --dataset "$dataset" \
    --max-episodes 5 --threads 1 --json "$out/$name.json" --gif "$out/$name.gif" --gif-frames 100
}

for kind in cheetah-run-mixed walker-walk-random reacher-easy-random; do
  python -c "import minari, s2p_gym; minari.load_dataset('s2p/$kind', download=True)"
done
# shellcheck disable=SC2086
{
  arm cheetah-body s2p/cheetah-run-mixed "$minutes" $BODY $L2 &
  arm cheetah-paper s2p/cheetah-run-mixed "$minutes" --image-encoder $L2 &
  wait
  arm walker-body s2p/walker-walk-random "$minutes" $BODY --pe-frequencies 6 $L2 &
  arm walker-paper s2p/walker-walk-random "$minutes" --pe-frequencies 6 $L2 &
  wait
  # reacher: the paper's architecture with L1 alone (its squared error erases the arm); its
  # recorded run took 26.5 minutes for 2000 steps, the budget of both arms here.
  arm reacher-body s2p/reacher-easy-random 26.5 $BODY $L2 &
  arm reacher-paper s2p/reacher-easy-random 26.5 --adversarial-weight 0 &
  wait
}
