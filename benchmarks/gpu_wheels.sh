#!/usr/bin/env bash
# Fills a folder with the wheels an offline GPU machine needs for benchmarks/gpu_check.sh:
# those that a machine with CUDA torch and the usual scientific stack (numpy, h5py, pillow,
# tqdm, safetensors, typer, rich, absl-py, lxml, scipy, protobuf, requests, attrs, wrapt,
# cloudpickle, typing-extensions) lacks, for its Python version and platform, without their
# dependencies (each missing one is named here). What the suite's tasks never load is left
# out or trimmed, so that the folder stays well under the 64 MiB a lent machine takes along:
# labmaze (dm_control's locomotion mazes), mujoco-studio (MuJoCo's studio viewer), and from
# dm_control's wheel the locomotion and dog assets and the Blender add-on.
#
#   bash benchmarks/gpu_wheels.sh [DIR]                    # default .wheels (git-ignored)
#   PYTHON_VERSION=3.11 bash benchmarks/gpu_wheels.sh /tmp/wheels311
#
# Run it where pip reaches an index; the machine's Python is PYTHON_VERSION (3.12), its
# platform manylinux x86_64. The versions are those the tests run with.
set -euo pipefail
dir="${1:-.wheels}"
python_version="${PYTHON_VERSION:-3.12}"
wheels=(
  gymnasium==1.4.0 farama-notifications==0.0.6
  dm-control==1.0.52 dm-env==2.0 dm-tree==0.1.10 glfw==2.11.1 pyopengl==4.0.0
  mujoco==4.0.1 mujoco-core==4.0.1
  minari==0.5.4
  tyro==1.0.17 docstring-parser==0.18.0 typeguard==4.7.0
)
platforms=()
for tag in 2_17 2_24 2_27 2_28 2_31 2_34 2_35; do platforms+=(--platform "manylinux_${tag}_x86_64"); done
mkdir -p "$dir"
python -m pip download --quiet --no-deps --only-binary=:all: --implementation cp \
  --python-version "$python_version" "${platforms[@]}" --platform manylinux2014_x86_64 \
  -d "$dir" "${wheels[@]}"
python - "$dir" <<'PY'
"""Rewrites dm_control's wheel without what the suite's tasks never load (and its RECORD)."""
import sys
import zipfile
from pathlib import Path

DROPPED = ("dm_control/locomotion/", "dm_control/suite/dog_assets/", "dm_control/blender/",
           "dm_control/suite/all_domains.png")

def kept(name: str) -> bool:
    if name.startswith("dm_control/locomotion/"):
        return name.endswith(".py")  # its modules import; their assets are never read
    return not name.startswith(DROPPED)

for wheel in Path(sys.argv[1]).glob("dm_control-*.whl"):
    trimmed = wheel.with_suffix(".trimmed")
    with zipfile.ZipFile(wheel) as source, zipfile.ZipFile(trimmed, "w", zipfile.ZIP_DEFLATED) as target:
        for info in source.infolist():
            if not kept(info.filename):
                continue
            data = source.read(info)
            if info.filename.endswith(".dist-info/RECORD"):
                rows = data.decode().splitlines()
                data = ("\n".join(row for row in rows if kept(row.split(",", 1)[0])) + "\n").encode()
            target.writestr(info, data)
    trimmed.replace(wheel)
PY
ls -l "$dir"
du -sh "$dir"
