# The two set-up commands of the README: `make demo` and `make test`.
# Each creates or refreshes the local virtual environment from pyproject.toml first.
PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch, installed before everything else so that no multi-GB CUDA build is pulled in.
TORCH ?= torch==2.13.0
VISION_VENV ?= .venv-vision
VISION_TORCH ?= torch==2.14.1 torchvision==0.29.1
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv test test-e2e test-vision demo lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q $(TORCH)
	$(BIN)/pip install -q -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

lint: venv
	$(BIN)/ruff check relocalize pipelines tests
	$(BIN)/mypy relocalize

test: venv lint
	$(BIN)/python -m pytest -q -m "not slow and not vision and not ray"

test-e2e: venv
	$(BIN)/python -m pytest -q -m "slow or ray"; rc=$$?; [ $$rc -eq 0 ] || [ $$rc -eq 5 ]

$(VISION_VENV)/.installed: pyproject.toml
	test -x $(VISION_VENV)/bin/python || $(PYTHON) -m venv $(VISION_VENV)
	$(VISION_VENV)/bin/pip install -q --no-cache-dir $(VISION_TORCH)
	$(VISION_VENV)/bin/pip install -q -e ".[dev,vision]"
	touch $@

test-vision: $(VISION_VENV)/.installed
	$(VISION_VENV)/bin/python -m pytest -q -m vision; rc=$$?; [ $$rc -eq 0 ] || [ $$rc -eq 5 ]

demo: venv
	$(BIN)/python pipelines/demo.py --out out/demo

bench: venv
	$(BIN)/python pipelines/benchmarks.py

clean:
	rm -rf out .mypy_cache .ruff_cache .pytest_cache
