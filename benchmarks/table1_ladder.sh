#!/usr/bin/env bash
# The Table 1 ladder (docs/results/offline-rl.md#the-ladder): runs or resumes every rung of
# every cell whose inputs can be made here, then rewrites the report from whatever finished.
#
#   bash benchmarks/table1_ladder.sh OUT [RUNG...]
#   bash benchmarks/table1_ladder.sh runs/ladder 0          # rung 0 alone
#   bash benchmarks/table1_ladder.sh runs/ladder 1 2 3      # the augmentation rungs
#   PEER_PYTHON=/path/to/d3rlpy-venv/bin/python bash benchmarks/table1_ladder.sh runs/ladder peer
#
# Rung 0 (is the learner sound?): IQL on each cell's 50k real states (variant real) and on
# 100k (real100k, cells in CELLS_100K), SEEDS seeds of STEPS updates. "peer", its check:
# d3rlpy's IQL on the same states (PEER_PYTHON: a venv with d3rlpy, which pins its own
# gymnasium; .ci/d3rlpy_tests makes one), seeds PEER_SEEDS, PEER_STEPS updates (d3rlpy's
# batch is 256: half our speed per update), scored by the same evaluation.
# The two are separate jobs so that they can run side by side, one core each.
# Rung 1 (states: does model-based augmentation help?): real against real+imagined, 50k real
# states mixed at f = 0.5 with 50k imagined ones (`augment --states-only`: Algorithm 1 without
# the generator). Its inputs, each rebuilt where missing: the dynamics ensemble (the zoo's, or
# `train dynamics` on the cell's states for a task the zoo lacks); the rollout policy eta as
# the paper chooses it (section 4.2): random on mixed and expert data, and on random data a
# state-based offline policy, `train eta` (IQL, seed 0, ETA_STEPS updates; its policy is kept
# under benchmarks/results/table1/etas/: commit it, a later sitting skips the run); the
# uncertainty as the paper found best (appendix B.2): ens_var on random data, max_var on
# mixed; the reward of the predicted next state where the task has one (reacher, ball-in-cup),
# else the ensemble's.
# Rungs 2 and 3 (pixels): IQL on the features of a state encoder (`train state-encoder` on the
# cell's 50k pixel dataset, seed 0, ENCODER_STEPS steps: the frame stack's state, kept in
# float16 under benchmarks/results/table1/encoders/: commit it), one experiment folder per cell. Rung 2: real, real+oracle (the same kind of imagined transitions,
# MuJoCo's frames: reacher, cartpole, ball-in-cup, whose state determines the physics) and
# real100k; rung 3 adds real+s2p (the zoo's generator), and trains rung 2's variants where
# they are missing.
# REPRESENTATION picks the encoder of rungs 2 and 3: "encoder" (the default) or
# "encoder-periodic" (`--periodic-angles`: the unbounded hinge angles as sine and cosine), each
# with its own encoders (<cell>, <cell>-periodic) and results (pixels-<REPRESENTATION>_...).
# ALGO picks the learner of every rung's experiments: iql (the default) or cql, each with its
# own folders (<cell>-<ALGO>) and results (<rung>_<cell>_<ALGO>.json); CQL's update costs 7-9
# IQL updates (docs/results/offline-rl.md#updates-per-second), so it is meant for one cell.
# IMAGINED_TRANSITIONS (unset: as many as the real
# data), ENCODER_STEPS and a MINARI_DATASETS_PATH of its own make a dry run:
# STEPS=200 ETA_STEPS=200 ENCODER_STEPS=20 IMAGINED_TRANSITIONS=500 CELLS=... in a scratch clone
# without the committed runs (rm -r benchmarks/results/table1/finished): a committed experiment
# asked for other STEPS is resumed, and the experiment refuses other settings by name.
#
# Every input is rebuilt from its id and seed where missing: the states-only datasets
# (`datasets build <cell> --states-only`, the same transitions as the pixel build) and the
# 100k ones in a Minari root of their own under OUT (keep OUT relative, e.g. runs/ladder: the
# records name it). Every run resumes from its checkpoint (`experiment --resume`; a peer run
# restarts). Seeds train one at a time, and after each the experiment's record, every finished
# run's summary and results.json are copied under benchmarks/results/table1/finished/ (commit them):
# on an empty machine the committed summaries are restored first, so finished runs are not
# trained again and a later sitting continues where this one stopped.
set -euo pipefail
out=${1:?usage: table1_ladder.sh OUT [RUNG...]}
shift
rungs=("${@:-0}")
cells=(${CELLS:-reacher-easy-random cartpole-swingup-random ball-in-cup-catch-random cheetah-run-mixed})
cells_100k=" ${CELLS_100K-reacher-easy-random cartpole-swingup-random} "  # set empty: none
seeds=${SEEDS:-3}
steps=${STEPS:-100000}
peer_seeds=(${PEER_SEEDS:-0})
eta_steps=${ETA_STEPS:-$steps}
encoder_steps=${ENCODER_STEPS:-3000}
representation=${REPRESENTATION:-encoder}
case $representation in
encoder) encoder_flags=() ;;
encoder-periodic) encoder_flags=(--periodic-angles) ;;
*) echo "REPRESENTATION=$representation: expected encoder or encoder-periodic" >&2 && exit 2 ;;
esac
encoder_suffix=${representation#encoder}  # "" or -periodic: the encoder's folder names
algo=${ALGO:-iql}
case $algo in
iql) saved_suffix="" ;;  # IQL's saved runs keep the names they were committed under
cql) saved_suffix=-cql ;;
*) echo "ALGO=$algo: expected iql or cql" >&2 && exit 2 ;;
esac
results=benchmarks/results/table1
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=1
S2P="python -m s2p_gym"
mkdir -p "$out" "$results/peer"

has_dataset() {  # has_dataset ID [ROOT]
  MINARI_DATASETS_PATH=${2:-${MINARI_DATASETS_PATH:-$HOME/.minari/datasets}} python -c \
    "import minari, s2p_gym, sys; minari.load_dataset(sys.argv[1])" "$1" >/dev/null 2>&1
}

states_inputs() {  # states_inputs CELL: the 50k states dataset
  has_dataset "s2p/$1-states" || $S2P datasets build "$1" --states-only
}

real100k_inputs() {  # real100k_inputs CELL NAME: the 100k dataset of an experiment, its folder
  local cell=$1 id=s2p/$1 flags=()
  [ "$2" = state ] && id+=-states flags+=(--states-only)
  has_dataset "$id" "$out/datasets-100k" ||
    MINARI_DATASETS_PATH=$out/datasets-100k $S2P datasets build "$cell" --steps 100000 \
      "${flags[@]}" >&2 || return 1
  ls -d "$out/datasets-100k/$id-v"* | sort -V | tail -1  # the newest version built there
}

# The two questions print yes or no, so that a Python that fails stops the ladder (exit 2),
# not a no; `exit`, unlike set -e, holds inside an if.
in_zoo() {  # in_zoo TASK: whether the zoo ships TASK's models
  local answer
  answer=$(python -c "import sys; from s2p_gym.zoo import has_entry
print('yes' if has_entry(sys.argv[1]) else 'no')" "$1") || exit 2
  [ "$answer" = yes ]
}

has_next_state_reward() {  # has_next_state_reward TASK
  local answer
  answer=$(python -c "import sys; from s2p_gym.tasks import get_task
print('no' if get_task(sys.argv[1]).next_state_reward is None else 'yes')" "$1") || exit 2
  [ "$answer" = yes ]
}

finished_run() {  # finished_run FOLDER [STEPS]: the run scaffold writes summary.json last;
  [ -f "$1/summary.json" ] || return 1  # with STEPS, a run stopped short of them is not done
  [ -z "${2:-}" ] || python -c "import json, sys
sys.exit(json.load(open(sys.argv[1]))['steps'] < int(sys.argv[2]))" "$1/summary.json" "$2"
}

resume_flag() {  # resume_flag FOLDER: --resume where a run was begun
  [ -d "$1" ] && echo --resume || true
}

uncertainty() {  # uncertainty CELL: the paper's choice (appendix B.2), ens_var on random data
  [ "${1##*-}" = random ] && echo ens_var || echo max_var
}

has_oracle() {  # has_oracle TASK: whether the observed state determines the physics state
  local answer
  answer=$(python -c "import sys; from s2p_gym.envs.state_physics import ORACLE_TASKS
print('yes' if sys.argv[1] in ORACLE_TASKS else 'no')" "$1") || exit 2
  [ "$answer" = yes ]
}

imagined_id() {  # imagined_id CELL MODE: the name of the imagined data, its recipe spelled out
  local id  # MODE states (rung 1), oracle (rung 2: MuJoCo's frames) or s2p (rung 3: the zoo's)
  case $2 in
  states) id=s2p/$1-states-s2p ;;
  oracle) id=s2p/$1-oracle ;;
  s2p) id=s2p/$1-s2p ;;
  esac
  id+=-$(uncertainty "$1" | tr _ -)
  has_next_state_reward "${1%-*}" && id+=-next-state
  echo "$id"
}

keep_eta() {  # keep_eta CELL: commit-ready copy of the eta this machine trained, once finished
  local eta=$out/eta/$1 shipped=$results/etas/$1
  [ -f "$shipped/policy.json" ] && return 0
  finished_run "$eta" "$eta_steps" || return 0
  # Kept at full precision: a rounded eta would roll out other imagined states than the runs
  # already committed saw. Copied beside, then renamed: a cut copy is never taken for one.
  rm -rf "$shipped.partial" && mkdir -p "$shipped.partial"
  cp "$eta/policy.json" "$eta/policy.safetensors" "$eta/summary.json" "$eta/eval.csv" \
    "$shipped.partial/"
  mv "$shipped.partial" "$shipped"
}

imagined_inputs() {  # imagined_inputs CELL MODE: the ensemble, eta and 50k imagined transitions
  local cell=$1 mode=$2 task=${1%-*} kind=${1##*-} id args=()
  id=$(imagined_id "$cell" "$mode")
  if has_dataset "$id"; then
    [ "$kind" = random ] && keep_eta "$cell"  # the eta that rolled it out, where it is here
    return 0
  fi
  states_inputs "$cell"  # eta and a missing ensemble learn from the cell's states
  if ! in_zoo "$task"; then
    local dynamics=$out/dynamics/$cell
    finished_run "$dynamics" ||
      $S2P train dynamics --dataset "s2p/$cell-states" --out "$dynamics" $(resume_flag "$dynamics")
    args+=(--dynamics "$dynamics")
  fi
  if [ "$kind" = random ]; then
    local eta=$out/eta/$cell shipped=$results/etas/$cell
    if [ ! -f "$shipped/policy.json" ]; then
      finished_run "$eta" "$eta_steps" ||
        $S2P train eta --dataset "s2p/$cell-states" --seed 0 --steps "$eta_steps" \
          --eval-every 10000 --eval-episodes 10 --out "$eta" $(resume_flag "$eta")
      keep_eta "$cell"
    fi
    args+=(--policy "$shipped")
  else
    args+=(--policy random)
  fi
  has_next_state_reward "$task" && args+=(--reward next-state)
  case $mode in
  states) args+=(--dataset "s2p/$cell-states" --states-only) ;;
  oracle) args+=(--dataset "s2p/$cell" --oracle) ;;
  s2p) args+=(--dataset "s2p/$cell") ;;  # the zoo's generator
  esac
  $S2P augment --uncertainty "$(uncertainty "$cell")" --name "$id" "${args[@]}" \
    ${IMAGINED_TRANSITIONS:+--transitions "$IMAGINED_TRANSITIONS"}
}

pixel_inputs() {  # pixel_inputs CELL: the 50k pixel dataset and the state encoder
  local cell=$1 run=$out/encoders/$1$encoder_suffix shipped=$results/encoders/$1$encoder_suffix
  has_dataset "s2p/$cell" || $S2P datasets build "$cell"
  [ -f "$shipped/state_encoder.json" ] && return 0
  finished_run "$run" "$encoder_steps" ||
    $S2P train state-encoder --dataset "s2p/$cell" --seed 0 --steps "$encoder_steps" \
      "${encoder_flags[@]}" --out "$run" $(resume_flag "$run")
  # The runs read the float16 copy committed here: the same model on every machine.
  python -c "import sys; from s2p_gym.models.state_encoder import StateEncoder
StateEncoder.load(sys.argv[1]).save(sys.argv[2], half=True)" "$run" "$shipped" || exit 2
  cp "$run/summary.json" "$run/log.csv" "$shipped/"
}

saved_runs() {  # saved_runs NAME CELL: where the committed copy of an experiment lives
  echo "$results/finished/$1/$2$saved_suffix"
}

restore() {  # restore FOLDER SAVED: an experiment begun on another machine continues here
  local folder saved
  folder=$(realpath -m "$1") saved=$(realpath -m "$2")
  [ -f "$saved/experiment.json" ] || return 0
  mkdir -p "$folder"
  # Every committed summary this machine lacks (a local folder may be older than the commit);
  # the record last, so that a cut restore is restored again.
  (cd "$saved" && find . -path '*/seed*/summary.json' -print0 |
    xargs -0 -r -I{} cp -n --parents {} "$folder")
  [ -f "$folder/results.json" ] || cp "$saved/results.json" "$folder/"
  [ -f "$folder/experiment.json" ] || cp "$saved/experiment.json" "$folder/"
}

save() {  # save FOLDER SAVED: the record, each finished run's summary and the results
  local folder saved summary
  folder=$(realpath -m "$1") saved=$(realpath -m "$2")
  mkdir -p "$saved"
  # Only runs with all their steps: a committed summary of a cut run, restored on a machine
  # without its checkpoint, could neither resume nor be retrained.
  (cd "$folder" && find . -path '*/seed*/summary.json' -print0) |
    while IFS= read -r -d '' summary; do
      finished_run "$folder/$(dirname "$summary")" "$steps" &&
        (cd "$folder" && cp --parents "$summary" "$saved")
    done
  cp "$folder/experiment.json" "$saved/experiment.json.partial"
  mv "$saved/experiment.json.partial" "$saved/experiment.json"
  cp "$folder/results.json" "$saved/results.json.partial"
  mv "$saved/results.json.partial" "$saved/results.json"
}

finished_seeds() {  # finished_seeds FOLDER VARIANT...: the fewest finished runs of a variant
  python - "$steps" "$algo" "$@" <<'PY'
import json, sys
from pathlib import Path

steps, algo, folder, names = int(sys.argv[1]), sys.argv[2], Path(sys.argv[3]), sys.argv[4:]
results = folder / "results.json"
payload = json.loads(results.read_text()) if results.is_file() else {"variants": {}}
train = payload.get("config", {}).get("train", {})
if payload["variants"] and (train.get("steps"), train.get("algo")) != (steps, algo):
    print(0)  # other settings: the experiment's --resume names them and stops
else:
    print(min(payload["variants"].get(name, {}).get("finished", 0) for name in names))
PY
}

experiment() {  # experiment CELL NAME SEEDS VARIANT... : grow one experiment folder to SEEDS
  local cell=$1 name=$2 count=$3  # NAME: state (rungs 0-1) or pixels-<REPRESENTATION> (2-3)
  shift 3
  local folder=$out/$name/$cell-$algo saved dataset=s2p/$cell extra=()
  saved=$(saved_runs "$name" "$cell")
  restore "$folder" "$saved"
  # A cell that already has the seeds has nothing to train: its datasets are not loaded, and
  # results an interrupted sitting did not save yet are saved now.
  local finished
  finished=$(finished_seeds "$folder" "$@") || exit 2
  if ((finished >= count)); then
    cmp -s "$folder/results.json" "$saved/results.json" ||
      save_results "$folder" "$saved" "$name" "$cell"
    return 0
  fi
  if [ "$name" = state ]; then
    states_inputs "$cell"
    dataset+=-states extra+=(--observation state)
  else
    pixel_inputs "$cell"
    extra+=(--latent-model "$results/encoders/$cell$encoder_suffix")
  fi
  # Each variant's inputs are made only where a run is left to train.
  if [[ " $* " == *" real+imagined "* ]]; then
    imagined_inputs "$cell" states
    extra+=(--imagined-dataset "$(imagined_id "$cell" states)")
  fi
  if [[ " $* " == *" real+oracle "* ]]; then
    imagined_inputs "$cell" oracle
    extra+=(--oracle-dataset "$(imagined_id "$cell" oracle)")
  fi
  if [[ " $* " == *" real+s2p "* ]]; then
    imagined_inputs "$cell" s2p
    extra+=(--synthetic-dataset "$(imagined_id "$cell" s2p)")
  fi
  if [[ " $* " == *" real100k "* ]]; then
    local real100k
    real100k=$(real100k_inputs "$cell" "$name") || exit 2
    extra+=(--real100k-dataset "$real100k")
  fi
  [ -f "$folder/experiment.json" ] && extra+=(--resume)
  $S2P experiment "$dataset" --algo "$algo" --variants "$@" --seeds "$count" \
    --steps "$steps" --eval-every 10000 --eval-episodes 10 --out "$folder" "${extra[@]}"
  save_results "$folder" "$saved" "$name" "$cell"
}

save_results() {  # save_results FOLDER SAVED NAME CELL: the committed copies and the report's JSON
  local report=$results/${3}_${4//-/_}_$algo.json
  save "$1" "$2"
  cp "$1/results.json" "$report.partial" && mv "$report.partial" "$report"
}

for rung in "${rungs[@]}"; do
  case $rung in
  0)
    # Seed by seed across the cells (each lands as it finishes, every cell gets its first
    # seed before any gets its third), real first: the column every later rung compares with.
    for ((count = 1; count <= seeds; count++)); do
      for cell in "${cells[@]}"; do
        experiment "$cell" state "$count" real
      done
    done
    for ((count = 1; count <= seeds; count++)); do
      for cell in "${cells[@]}"; do
        [[ $cells_100k == *" $cell "* ]] && experiment "$cell" state "$count" real real100k
      done
    done
    ;;
  1)
    for ((count = 1; count <= seeds; count++)); do
      for cell in "${cells[@]}"; do
        experiment "$cell" state "$count" real real+imagined
      done
    done
    ;;
  2 | 3)
    for ((count = 1; count <= seeds; count++)); do
      for cell in "${cells[@]}"; do
        variants=(real)
        has_oracle "${cell%-*}" && variants+=(real+oracle)
        [[ $cells_100k == *" $cell "* ]] && variants+=(real100k)
        [ "$rung" = 3 ] && in_zoo "${cell%-*}" && variants+=(real+s2p)
        experiment "$cell" "pixels-$representation" "$count" "${variants[@]}"
      done
    done
    ;;
  peer)
    for cell in "${cells[@]}"; do
      states_inputs "$cell"
      for seed in "${peer_seeds[@]}"; do
        "${PEER_PYTHON:?set PEER_PYTHON to a python with d3rlpy}" benchmarks/peer_learners.py \
          "s2p/$cell-states" --algo iql --seed "$seed" --steps "${PEER_STEPS:-$steps}" \
          --out "$results/peer"
      done
    done
    ;;
  *) echo "rung $rung: not prepared (rungs: 0, 1, 2, 3, peer)" >&2 && exit 2 ;;
  esac
done
python benchmarks/table1_report.py --ladder "$results" --out docs/results/table1-ladder.md
