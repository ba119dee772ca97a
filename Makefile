# The README's two set-up commands, spelled out. CI runs `make test` in a fresh virtual
# environment (see .ci/run); the tests install the torchrl and ray extras too: the torchrl
# adapter is tested against torchrl itself, the Ray executors against a local Ray instance.
PYTHON ?= python
# Which build of torch==2.13.0: empty takes it from pip's configured index (on Linux, PyPI's is
# a CUDA build of a few GB, which runs on a CPU too); a PyTorch wheel index picks the build,
# e.g. TORCH_INDEX=https://download.pytorch.org/whl/cpu for the CPU one. Torch goes first, so
# that the package's "torch>=2.2,<3" finds it installed.
TORCH_INDEX ?=
INSTALL = $(PYTHON) -m pip install torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) \
	&& $(PYTHON) -m pip install -e

# One worker per core, each test file on one worker (so a module's fixture, such as the one
# torchrun launch or the local Ray instance, starts once).
PYTEST_WORKERS = -n auto --dist loadfile

.PHONY: demo test wheel-check format

demo:
	$(INSTALL) . && s2p-gym demo --out runs/demo

test:
	$(INSTALL) ".[dev,torchrl,ray]" && ruff check . && ruff format --check . && $(PYTHON) -m pytest $(PYTEST_WORKERS) --durations=15

# A wheel, installed in a fresh environment outside the checkout, builds and loads a dataset
# (CI runs it after `make test`).
wheel-check:
	bash .ci/wheel_install

format:
	ruff format . && ruff check --fix .
