# Two commands do all set-up on a fresh machine (only package registries needed):
#   make run    create the environment if missing, then run the default workflow
#   make test   create the environment if missing, then run the test suite
# `make bench` runs the benchmarks (JSON under results/bench/); `make interop` imports one line
# of a finished run (`make run`) into Blender (bpy from PyPI, its own venv) and checks it.
# `make faults` runs the full fault injection (python -m lipsync.faults); `make cluster-test`
# the demo on a real one-machine SLURM cluster (root; scripts/slurm-cluster.sh).

SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
UV_VERSION := 0.13.14
# Debian packages the wheels need at run time (EGL for headless rendering).
DEBIAN_PACKAGES := libgl1 libegl1 libegl-mesa0 libgl1-mesa-dri
# Only the tests need a browser: the report page is rendered in headless Chromium.
TEST_DEBIAN_PACKAGES := chromium
STAMP := $(VENV)/.installed
# The report's 3D player: three.js from npm, bundled (package.json, package-lock.json).
PLAYER := player/dist/player.js
# Blender as a Python module, for `make interop` only (about 1.6 GB installed).
INTEROP_VENV := .venv-interop
BPY_VERSION := 4.2.0
BLENDER_DEBIAN_PACKAGES := libx11-6 libxi6 libxxf86vm1 libxfixes3 libxrender1 libsm6 libxkbcommon0 libgl1
INTEROP_RESULTS ?= results

.PHONY: env run test bench interop faults cluster-test clean

env: $(STAMP) $(PLAYER)

$(STAMP): pyproject.toml uv.lock scripts/setup-system.sh
	bash scripts/setup-system.sh $(DEBIAN_PACKAGES)
	@python3 -m uv --version 2>/dev/null | grep -q "$(UV_VERSION)" || \
		python3 -m pip install --quiet "uv==$(UV_VERSION)"
	python3 -m uv sync --frozen --extra test --compile-bytecode
	touch $@

$(PLAYER): package.json package-lock.json player/player.js
	@command -v npm >/dev/null || bash scripts/setup-system.sh nodejs npm
	npm ci --no-audit --no-fund
	npm run build

$(INTEROP_VENV)/.installed:
	bash scripts/setup-system.sh $(BLENDER_DEBIAN_PACKAGES)
	python3 -m uv venv --clear --python 3.11 $(INTEROP_VENV)
	python3 -m uv pip install --python $(INTEROP_VENV)/bin/python "bpy==$(BPY_VERSION)"
	touch $@

run: env
	$(VENV)/bin/snakemake --profile profiles/default

test: env
	bash scripts/setup-system.sh $(TEST_DEBIAN_PACKAGES)
	$(VENV)/bin/pytest -q

bench: env
	$(PY) -m lipsync.bench all

# INTEROP_ARGS="--character ict_facekit --utterance bbaf2n" picks the line (default: the first).
interop: env $(INTEROP_VENV)/.installed
	$(PY) -m lipsync.interop $(INTEROP_RESULTS) $(INTEROP_ARGS) -o $(INTEROP_RESULTS)/interop/expect.json
	$(INTEROP_VENV)/bin/python scripts/blender_interop.py $(INTEROP_RESULTS)/interop/expect.json $(INTEROP_RESULTS)/interop

faults: env
	$(PY) -m lipsync.faults --json results/bench/faults.json

cluster-test: env
	LIPSYNC_CLUSTER_TEST=1 LIPSYNC_CLUSTER_REPORT=results/bench/cluster.json $(VENV)/bin/pytest -q -s tests/test_cluster.py

clean:
	rm -rf results .snakemake
