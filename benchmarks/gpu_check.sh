#!/usr/bin/env bash
# The first check on an offline GPU machine that has CUDA torch but none of s2p-gym's other
# dependencies: installs what is missing from a folder of wheels, without an index, then runs
# benchmarks/gpu_check.py on the GPU within LIMIT seconds (480) and writes OUT/gpu_check.json
# (device, precision settings, images/s, frames/s, updates/s).
#
#   bash benchmarks/gpu_check.sh [OUT]                       # default runs/gpu_check
#   DEVICE=cpu TINY=1 bash benchmarks/gpu_check.sh /tmp/dry  # the CPU dry run of the tests
#
# Environment: WHEELS (.wheels, filled by benchmarks/gpu_wheels.sh where pip reaches an
# index), SITE (where they install, /tmp/s2p-gym-site), DEVICE (cuda: never the CPU when a GPU
# was asked for), TINY (1: toy sizes), MUJOCO_GL (egl), LIMIT (seconds, 480).
# s2p-gym itself runs from this source tree (PYTHONPATH); only its dependencies install.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-runs/gpu_check}"
wheels="${WHEELS:-.wheels}" site="${SITE:-/tmp/s2p-gym-site}" device="${DEVICE:-cuda}"
export MUJOCO_GL="${MUJOCO_GL:-egl}" PYTHONUNBUFFERED=1
source benchmarks/offline_install.sh
flags=(--device "$device" --out "$out")
[[ "${TINY:-0}" == 1 ]] && flags+=(--tiny)
timeout "${LIMIT:-480}" python benchmarks/gpu_check.py "${flags[@]}"
