#!/usr/bin/env bash
# A zoo candidate on a GPU machine: install, build one dataset with one worker per core, train
# the paper-width generator (paper, appendix: w 512, 32 to 256 channels, MAT hidden 64) at
# 128 px for a given number of minutes, train its dynamics ensemble, evaluate the generator on
# held-out episodes, and leave everything in one folder ready for `s2p-gym zoo export`.
#
#   bash benchmarks/gpu_zoo_run.sh OUT [TASK-KIND] [MINUTES]        # e.g. runs/gpu cheetah-run-mixed 8
#   DEVICE=cpu TINY=1 bash benchmarks/gpu_zoo_run.sh /tmp/dry reacher-easy-random 0.2
#
# Environment: WHEELS (.wheels) and SITE, as for benchmarks/gpu_check.sh: what the machine
# lacks installs from that folder without an index; IMAGE_SIZE (128), STEPS (dataset steps,
# 50000), WORKERS (one per core), BATCH (chains per step, 16), DEVICE (cuda: a machine whose
# torch sees no GPU stops here instead of training on the CPU; cpu for the dry run). Run
# again, the same command continues the generator for another MINUTES (and finishes whatever
# was cut short).
set -euo pipefail
out="${1:?usage: gpu_zoo_run.sh OUT [TASK-KIND] [MINUTES]}"
name="${2:-cheetah-run-mixed}"
minutes="${3:-8}"
cd "$(dirname "$0")/.."
size="${IMAGE_SIZE:-128}" steps="${STEPS:-50000}" batch="${BATCH:-16}" device="${DEVICE:-cuda}"
wheels="${WHEELS:-.wheels}" site="${SITE:-/tmp/s2p-gym-site}"
workers="${WORKERS:-$(nproc)}"
width=(--w-dim 512 --base-channels 32 --max-channels 256 --mat-hidden 64)
dynamics_steps=()
if [[ "${TINY:-0}" == 1 ]]; then  # seconds on a CPU: the same steps, at toy sizes
  size=32 steps=500 batch=2 workers=2 dynamics_steps=(--max-steps 200)
  width=(--w-dim 16 --base-channels 4 --max-channels 16 --mat-hidden 4)
fi
export MINARI_DATASETS_PATH="$out/datasets" MUJOCO_GL="${MUJOCO_GL:-egl}" PYTHONUNBUFFERED=1
mkdir -p "$out"
log="$out/gpu_zoo_run.log"
exec > >(tee -a "$log") 2>&1
echo "== $(date -u +%FT%TZ) $name, ${minutes} min, ${size} px, device $device"

source benchmarks/offline_install.sh

resume_if() { [[ -e "$1" ]] && echo --resume || true; }
s2p="python -m s2p_gym"
dataset="s2p/$name"
compgen -G "$MINARI_DATASETS_PATH/$dataset-v*/data" > /dev/null ||  # any version built
  $s2p datasets build "$name" --image-size "$size" --steps "$steps" --workers "$workers"
start=$(date +%s)
$s2p train generator --dataset "$dataset" --out "$out/generator" "${width[@]}" \
  --batch-size "$batch" --steps 100000000 --max-minutes "$minutes" --checkpoint-every 1000 \
  --sample-every 1000 --device "$device" $(resume_if "$out/generator/checkpoints")
echo "generator: $(( $(date +%s) - start )) s"
[[ -f "$out/dynamics/summary.json" ]] ||
  $s2p train dynamics --dataset "$dataset" --out "$out/dynamics" --device "$device" \
    "${dynamics_steps[@]}" $(resume_if "$out/dynamics/checkpoints")
$s2p evaluate generator --checkpoint "$out/generator" --dataset "$dataset" --max-episodes 5 --device "$device" \
  --json "$out/generator_evaluation.json" --gif "$out/generator_evaluation.gif" --gif-frames 100
task="${name%-*}"
echo "== done; to add it to the zoo:"
echo "s2p-gym zoo export $task --generator $out/generator --dynamics $out/dynamics" \
  "--evaluation $out/generator_evaluation.json"
