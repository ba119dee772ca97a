#!/usr/bin/env bash
# The floor-maps experiment of docs/results/generator.md ("Floor maps"): the body-map recipe
# with --floor-maps on walker-walk-mixed and cheetah-run-mixed, scored on 5 held-out episodes
# of its training set and on unseen random and expert episodes (another build seed), beside
# the shipped zoo entry of the task on the same unseen episodes.
#
#   bash benchmarks/floor_maps.sh OUT datasets|train|evaluate TASK
#
# MINUTES (unset: no limit) stops training there with a checkpoint, whatever the step: the
# recorded runs had 52 (walker) and 55 (cheetah) minutes on the crowded 2-core machine.
# TASK is walker-walk or cheetah-run. OUT/datasets holds the training sets, OUT/unseen the
# unseen episodes (separate MINARI_DATASETS_PATHs: the ids are the same); the JSONs go to
# OUT/eval (benchmarks/results/floor/ holds the recorded ones).
set -euo pipefail
out=${1:?usage: floor_maps.sh OUT datasets|train|evaluate TASK}
stage=${2:?usage: floor_maps.sh OUT datasets|train|evaluate TASK}
task=${3:?usage: floor_maps.sh OUT datasets|train|evaluate TASK}
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=1
S2P="python -m s2p_gym"
name=${task%%-*}
case $task in
  walker-walk) train_flags="--steps 2200 --pe-frequencies 6" ;;
  cheetah-run) train_flags="--steps 2500" ;;
  *) echo "TASK must be walker-walk or cheetah-run, got $task" >&2; exit 2 ;;
esac

case $stage in
  datasets)
    MINARI_DATASETS_PATH=$out/datasets $S2P datasets build "$task-mixed" --workers 1
    for kind in expert random; do
      MINARI_DATASETS_PATH=$out/unseen $S2P datasets build "$task-$kind" --seed 1000 \
        --steps 2500 --workers 1
    done
    ;;
  train)
    resume=""
    [ -d "$out/$name/checkpoints" ] && resume="--resume"
    [ -n "${MINUTES:-}" ] && resume="$resume --max-minutes $MINUTES"
    # shellcheck disable=SC2086
    MINARI_DATASETS_PATH=$out/datasets $S2P train generator --dataset "s2p/$task-mixed" \
      --out "$out/$name" $train_flags --pose-maps --image-encoder --image-skips \
      --adversarial-weight 0 --l1-weight 0 --l2-weight 10 --checkpoint-every 250 \
      --sample-every 250 --holdout-eval-episodes 2 --threads 1 --floor-maps $resume
    ;;
  evaluate)
    mkdir -p "$out/eval"
    evaluate() {  # evaluate CHECKPOINT DATASETS_PATH DATASET NAME
      MINARI_DATASETS_PATH=$2 $S2P evaluate generator --checkpoint "$1" --dataset "$3" \
        --max-episodes 5 --horizons 1 --stride 50 --lpips-net none --threads 1 \
        --json "$out/eval/$4.json" --gif "$out/eval/$4.gif" --gif-frames 100
    }
    evaluate "$out/$name" "$out/datasets" "s2p/$task-mixed" "${name}_heldout"
    for kind in random expert; do
      evaluate "$out/$name" "$out/unseen" "s2p/$task-$kind" "${name}_unseen_$kind"
      evaluate "s2p_gym/zoo/$task" "$out/unseen" "s2p/$task-$kind" "zoo_${name}_unseen_$kind"
    done
    ;;
  *) echo "stage must be datasets, train or evaluate, got $stage" >&2; exit 2 ;;
esac
