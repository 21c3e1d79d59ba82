# Two commands do all set-up on a fresh machine (only package registries needed):
#   make run    create the environment if missing, then run the default workflow
#   make test   create the environment if missing, then run the test suite
# `make bench` runs the benchmarks (JSON under results/bench/).

SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
UV_VERSION := 0.13.14
# Debian packages the wheels need at run time (EGL for headless rendering).
DEBIAN_PACKAGES := libgl1 libegl1 libegl-mesa0 libgl1-mesa-dri
# Only the tests need a browser: the report page is rendered in headless Chromium.
TEST_DEBIAN_PACKAGES := chromium
STAMP := $(VENV)/.installed

.PHONY: env run test bench clean

env: $(STAMP)

$(STAMP): pyproject.toml uv.lock scripts/setup-system.sh
	bash scripts/setup-system.sh $(DEBIAN_PACKAGES)
	@python3 -m uv --version 2>/dev/null | grep -q "$(UV_VERSION)" || \
		python3 -m pip install --quiet "uv==$(UV_VERSION)"
	python3 -m uv sync --frozen --extra test --compile-bytecode
	touch $@

run: env
	$(VENV)/bin/snakemake --profile profiles/default

test: env
	bash scripts/setup-system.sh $(TEST_DEBIAN_PACKAGES)
	$(VENV)/bin/pytest -q

bench: env
	$(PY) -m lipsync.bench all

clean:
	rm -rf results .snakemake
