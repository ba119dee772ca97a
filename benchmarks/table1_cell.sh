#!/usr/bin/env bash
# One cell of the paper's Table 1 in the latent-space protocol (docs/results/offline-rl.md):
# every input the cell needs, then the experiment, each step skipped when its output exists.
#
#   bash benchmarks/table1_cell.sh DATASET ALGO OUT [LATENT_STEPS]
#   bash benchmarks/table1_cell.sh s2p/reacher-easy-random iql runs/table1
#
# 1. eta (random datasets; the paper's Table 2): a state-based IQL on the dataset's own states;
#    mixed and expert datasets roll out uniform random actions.
# 2. The S2P dataset (the zoo's generator and dynamics of the task) and, for tasks whose state
#    determines the physics (reacher, cartpole, ball-in-cup), the oracle's: the same imagined
#    states rendered by MuJoCo. Uncertainty: ens_var on random datasets, max_var otherwise
#    (the paper's appendix found max_var over-penalising on random datasets).
# 3. A 100k-step real dataset, in a Minari root of its own under OUT.
# 4. The latent model on the real frames (LATENT_STEPS, default 4000: about 25 minutes of one
#    core with bf16 on a CPU with AMX; the paper: 300k on a GPU), at lr 1e-3 and decoder std
#    0.1: at SLAC's 1e-4 / sqrt(0.1) its posterior collapsed within such a budget
#    (docs/results/offline-rl.md). Precision auto: bf16 where the hardware has it (AMX,
#    AVX-512 BF16, GPUs), fp32 elsewhere, where emulated bf16 is tens of times slower.
# 5. The experiment: variants real, real+s2p, real100k (and real+oracle), 3 seeds, 100k
#    updates, 10 evaluation episodes, two runs at a time (one per core); results.json,
#    results.md and curves.png gather every run.
set -euo pipefail
dataset=${1:?usage: table1_cell.sh DATASET ALGO OUT [LATENT_STEPS]}
algo=${2:?usage: table1_cell.sh DATASET ALGO OUT [LATENT_STEPS]}
out=${3:?usage: table1_cell.sh DATASET ALGO OUT [LATENT_STEPS]}
latent_steps=${4:-4000}
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=1
S2P="python -m s2p_gym"
name=${dataset#s2p/}
task=${name%-*}
kind=${name##*-}
mkdir -p "$out"

python -c "import minari, s2p_gym; minari.load_dataset('$dataset', download=True)"
if [ "$kind" = random ]; then
  policy=$out/eta/$name uncertainty=ens_var
  [ -f "$policy/summary.json" ] || $S2P train eta --dataset "$dataset" --out "$policy"
else
  policy=random uncertainty=max_var
fi
augment() {  # augment NAME FLAGS...: one augmented dataset, unless it exists
  local id=$1
  shift
  python -c "import minari, s2p_gym; minari.load_dataset('$id')" 2>/dev/null && return 0
  $S2P augment --dataset "$dataset" --policy "$policy" --uncertainty "$uncertainty" \
    --name "$id" --threads 1 "$@"
}
augment "s2p/$name-s2p" --precision auto
variants=(real real+s2p real100k)
oracle=()
case $task in reacher-easy | cartpole-swingup | ball-in-cup-catch)
  augment "s2p/$name-oracle" --oracle
  variants+=(real+oracle)
  # the version its source gave it, named exactly: the experiment's record keeps the id
  oracle_folder=$(ls -d "${MINARI_DATASETS_PATH:-$HOME/.minari/datasets}/s2p/$name-oracle-v"* |
    sort -V | tail -1)
  oracle=(--oracle-dataset "s2p/$(basename "$oracle_folder")")
  ;;
esac
root100k=$out/datasets-100k
compgen -G "$root100k/s2p/$name-v*" >/dev/null ||
  MINARI_DATASETS_PATH=$root100k $S2P datasets build "$name" --steps 100000
real100k=$(ls -d "$root100k/s2p/$name-v"* | sort -V | tail -1)  # the current version's build
latent=$out/latent/$name
latent_done() {  # a run stopped by --max-minutes has a summary too: compare its steps
  python -c "import json, sys; sys.exit(json.load(open(sys.argv[1]))['steps'] < $latent_steps)" \
    "$latent/summary.json" 2>/dev/null
}
latent_done || $S2P train latent --dataset "$dataset" --out "$latent" \
  --steps "$latent_steps" --lr 1e-3 --decoder-std 0.1 --checkpoint-every 250 \
  --precision auto --threads 1 --resume

# Encode every dataset once, before the workers that share the cache start.
python - "$latent" "$dataset" "s2p/$name-s2p" "$real100k" \
  "${oracle[@]:1}" <<'PY'
import sys
from s2p_gym.offline.latent_features import cached_features
for dataset in sys.argv[2:]:
    print(dataset, "->", cached_features(sys.argv[1], dataset).folder)
PY

$S2P experiment "$dataset" --algo "$algo" --latent-model "$latent" --variants "${variants[@]}" \
  --real100k-dataset "$real100k" "${oracle[@]}" --steps 100000 \
  --eval-every 10000 --eval-episodes 10 --workers 2 --out "$out/$name-$algo" --resume
