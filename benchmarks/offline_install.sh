# Sourced by the GPU scripts (benchmarks/gpu_check.sh, benchmarks/gpu_zoo_run.sh) from the
# repository root: installs what pyproject.toml requires and this Python lacks from the folder
# of wheels $wheels into $site, without an index (s2p-gym itself runs from the source tree, on
# PYTHONPATH), then refuses to go on when $device is CUDA and torch sees none.
export PYTHONPATH="$PWD:$site${PYTHONPATH:+:$PYTHONPATH}"

# The distributions pyproject.toml requires that this Python lacks (checked by name, from
# outside the source tree, so that nothing is taken for installed because it is here).
missing() {
  (cd / && python - "$OLDPWD/pyproject.toml" <<'PY'
import importlib.metadata
import re
import sys
import tomllib

requirements = tomllib.loads(open(sys.argv[1]).read())["project"]["dependencies"]
for requirement in requirements:
    name = re.split(r"[<>=!~;\[ ]", requirement, maxsplit=1)[0]
    try:
        importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        print(name)
PY
  )
}

lacking="$(missing)"
if [[ -n "$lacking" ]]; then
  echo "s2p-gym: missing $(echo $lacking); installing from $wheels"
  if ! compgen -G "$wheels/*.whl" >/dev/null; then
    echo "s2p-gym: no wheels in $wheels: fill it with benchmarks/gpu_wheels.sh where pip" \
      "reaches an index (docs/usage.md, 'An offline GPU check')." >&2
    exit 1
  fi
  # Only the wheels of distributions this Python lacks: what it has stays as it is.
  install=()
  for wheel in "$wheels"/*.whl; do
    name="$(basename "$wheel" | cut -d- -f1)"
    python -c "import importlib.metadata as m, sys; m.version(sys.argv[1])" "$name" \
      2>/dev/null || install+=("$wheel")
  done
  python -m pip install --quiet --no-index --no-deps --no-compile --target "$site" "${install[@]}"
  lacking="$(missing)"
  if [[ -n "$lacking" ]]; then
    echo "s2p-gym: still missing after the install: $(echo $lacking)" >&2
    exit 1
  fi
fi

python - "$device" <<'PY'
import sys

import torch

device = sys.argv[1]
print(f"torch {torch.__version__}, CUDA {torch.version.cuda}, available {torch.cuda.is_available()}")
if device.startswith("cuda") and not torch.cuda.is_available():
    sys.exit(f"s2p-gym: DEVICE={device} but torch sees no CUDA device; not running on the CPU.")
PY
