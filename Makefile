# The README's two set-up commands, spelled out. CI runs `make test` (see .ci/run); the tests
# install the torchrl and ray extras too: the torchrl adapter is tested against torchrl itself,
# the Ray executors against a local Ray instance.
PYTHON ?= python
# The CPU build of torch comes first: a bare "torch" requirement may pull a multi-GB CUDA build.
INSTALL = $(PYTHON) -m pip install torch==2.13.0 -e

.PHONY: demo test wheel-check format

demo:
	$(INSTALL) . && s2p-gym demo --out runs/demo

test:
	$(INSTALL) ".[dev,torchrl,ray]" && ruff check . && ruff format --check . && $(PYTHON) -m pytest

# A wheel, installed in a fresh environment outside the checkout, builds and loads a dataset
# (CI runs it after `make test`).
wheel-check:
	bash .ci/wheel_install

format:
	ruff format . && ruff check --fix .
