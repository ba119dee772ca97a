#!/usr/bin/env bash
# The zoo's training queue: for each task, its dataset, dynamics ensemble and body-map
# generator (the recipe of docs/results/zoo.md), then scores on held-out episodes of the
# training dataset and on unseen random-action and expert episodes (built with another seed
# into a folder of their own, so they never shadow the real datasets).
#
#   bash benchmarks/zoo_queue.sh OUT TASK [TASK ...]     # e.g. runs/zoo ball-in-cup-catch
#
# Every stage is skipped when its output exists and a cut stage resumes from its checkpoint,
# so the same command continues after an interruption. Fixed step counts (not minutes) keep a
# resumed run the run that was not interrupted. Environment: KIND (mixed), GENERATOR_STEPS
# (2000), EVAL_SEED (1000), EVAL_STEPS (2500), GENERATOR (a generator run to reuse instead of
# training one, e.g. walker-walk's for walker-run), FLOOR_MAPS (1: the camera the tracking
# view follows as an input, docs/design.md "Floor maps"; for walker and cheetah), THREADS (1:
# torch threads of the generator's training; 2 where it runs alone on two cores).
set -euo pipefail
out=${1:?usage: zoo_queue.sh OUT TASK [TASK ...]}
shift
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=1 PYTHONUNBUFFERED=1
S2P="python -m s2p_gym"
kind=${KIND:-mixed} steps=${GENERATOR_STEPS:-2000} threads=${THREADS:-1}
floor_flag=""
[[ "${FLOOR_MAPS:-0}" == 1 ]] && floor_flag="--floor-maps"
eval_seed=${EVAL_SEED:-1000} eval_steps=${EVAL_STEPS:-2500}
eval_data="$out/unseen-datasets"
resume_if() { [[ -d "$1/checkpoints" ]] && echo --resume || true; }

for task in "$@"; do
  dataset="s2p/$task-$kind" run="$out/$task"
  mkdir -p "$run"
  echo "== $(date -u +%FT%TZ) $task ($dataset)"
  python -c "import minari, s2p_gym; minari.load_dataset('$dataset', download=True)"
  [[ -f "$run/dynamics/summary.json" ]] ||
    $S2P train dynamics --dataset "$dataset" --out "$run/dynamics" --threads 1 \
      $(resume_if "$run/dynamics")
  generator=${GENERATOR:-$run/generator}
  if [[ -z "${GENERATOR:-}" && ! -f "$run/generator/summary.json" ]]; then
    # shellcheck disable=SC2046
    $S2P train generator --dataset "$dataset" --out "$run/generator" --steps "$steps" \
      --pose-maps --image-encoder --image-skips --pe-frequencies 6 \
      --adversarial-weight 0 --l1-weight 0 --l2-weight 10 \
      --checkpoint-every 250 --sample-every 250 --holdout-eval-episodes 2 --threads "$threads" \
      $floor_flag $(resume_if "$run/generator")
  fi
  [[ -f "$run/held_out.json" ]] ||
    $S2P evaluate generator --checkpoint "$generator" --dataset "$dataset" --max-episodes 5 \
      --threads 1 --json "$run/held_out.json" --gif "$run/held_out.gif" --gif-frames 100
  for unseen in random expert; do
    [[ -f "$run/unseen_$unseen.json" ]] && continue
    compgen -G "$eval_data/s2p/$task-$unseen-v*" >/dev/null ||
      MINARI_DATASETS_PATH="$eval_data" $S2P datasets build "$task-$unseen" \
        --seed "$eval_seed" --steps "$eval_steps"
    MINARI_DATASETS_PATH="$eval_data" $S2P evaluate generator --checkpoint "$generator" \
      --dataset "s2p/$task-$unseen" --max-episodes 5 --threads 1 \
      --json "$run/unseen_$unseen.json" --gif "$run/unseen_$unseen.gif" --gif-frames 100
  done
  echo "== $(date -u +%FT%TZ) $task done"
done
