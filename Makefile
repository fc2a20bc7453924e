# The two set-up commands of the README: `make demo` and `make test`.
# Each creates or refreshes the local virtual environment from the lock files in requirements/ first
# (exact versions with hashes, installed with --no-deps so nothing outside the lock comes in); the
# version ranges for library users stay in pyproject.toml. `make lock` refreshes the locks.
PYTHON ?= python3
VENV ?= .venv
# torch is pinned by version, not by hash: its CPU build comes from a different index on each kind of
# machine. It is installed first, without its dependencies (those are in the lock), so that no
# multi-GB CUDA build is pulled in. On a machine whose default index serves the CUDA build, name the
# CPU index: `make TORCH_INDEX=https://download.pytorch.org/whl/cpu test`.
TORCH ?= $(shell cat requirements/torch.txt)
TORCH_INDEX ?=
VISION_VENV ?= .venv-vision
VISION_TORCH ?= $(shell cat requirements/torch-vision.txt)
DEV_LOCK := requirements/dev.lock
VISION_LOCK := requirements/vision.lock
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PIP_TOOLS ?= pip-tools==7.7.0
LOCK_VENV ?= .venv-lock
TORCH_INDEX_FLAG := $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX),)
COMPILE = CUSTOM_COMPILE_COMMAND="make lock" $(LOCK_VENV)/bin/pip-compile -q --generate-hashes --strip-extras --no-emit-index-url \
	--no-emit-find-links

.PHONY: venv test test-e2e test-vision demo demo-model demo-model-train lint bench lock fresh-check clean

$(STAMP): $(DEV_LOCK) requirements/torch.txt pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --no-deps $(TORCH_INDEX_FLAG) $(TORCH)
	$(BIN)/pip install -q --no-deps --require-hashes -r $(DEV_LOCK)
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	$(BIN)/pip check
	touch $(STAMP)

venv: $(STAMP)

lint: venv
	$(BIN)/ruff check relocalize pipelines tests
	$(BIN)/mypy relocalize pipelines

test: venv lint
	$(BIN)/python -m pytest -q -m "not slow and not vision and not ray"

test-e2e: venv
	$(BIN)/python -m pytest -q -m "slow or ray"; rc=$$?; [ $$rc -eq 0 ] || [ $$rc -eq 5 ]

$(VISION_VENV)/.installed: $(VISION_LOCK) requirements/torch-vision.txt pyproject.toml
	test -x $(VISION_VENV)/bin/python || $(PYTHON) -m venv $(VISION_VENV)
	$(VISION_VENV)/bin/pip install -q --no-cache-dir --no-deps $(VISION_TORCH)
	$(VISION_VENV)/bin/pip install -q --no-cache-dir --no-deps --require-hashes -r $(VISION_LOCK)
	$(VISION_VENV)/bin/pip install -q --no-deps --no-build-isolation -e .
	$(VISION_VENV)/bin/pip check
	touch $@

test-vision: $(VISION_VENV)/.installed
	$(VISION_VENV)/bin/python -m pytest -q -m vision; rc=$$?; [ $$rc -eq 0 ] || [ $$rc -eq 5 ]

demo: venv
	$(BIN)/python pipelines/demo.py --out out/demo

# The demo's learned front end, data/demo/mixture.pt: the `mixture` head of docs/results.md's 900 s
# study (twelve training sessions, three calibration sessions, the demo's regressor session 2012-10-28
# held out), trained and evaluated by pipelines/uncertainty.py (about 12 minutes on 2 cores).
# `make demo-model-train DEMO_MODEL_OUT=DIR` makes it under DIR (DEMO_MODEL_WORLD=K: the same recipe
# on the world of seed K); `make demo-model` also copies the checkpoint and its metrics into data/demo/
# (tests/test_demo_model.py checks they are reproduced).
DEMO_MODEL_OUT ?= out/demo-model
DEMO_MODEL_WORLD ?= 0
DEMO_MODEL_TRAIN := 2012-01-08,2012-01-22,2012-02-18,2012-03-17,2012-04-29,2012-05-11,2012-05-26,2012-06-15,2012-08-04,2012-09-28,2012-11-04,2012-12-01
DEMO_MODEL_VAL := 2012-02-04,2012-03-31,2012-08-20
DEMO_MODEL_TEST := 2012-10-28
demo-model-train: venv
	$(BIN)/relocalize synth $(DEMO_MODEL_OUT)/synthetic --seed $(DEMO_MODEL_WORLD) --duration-s 900 \
		--dates $(DEMO_MODEL_TRAIN),$(DEMO_MODEL_VAL),$(DEMO_MODEL_TEST) --no-progress
	$(BIN)/python pipelines/uncertainty.py --root $(DEMO_MODEL_OUT)/synthetic --out $(DEMO_MODEL_OUT) \
		--train $(DEMO_MODEL_TRAIN) --val $(DEMO_MODEL_VAL) --test $(DEMO_MODEL_TEST) --frame-stride 3 \
		--threads 2 --heads mixture --set train.epochs=12 --set train.patience=5 \
		--set input.resize_short=16 --set input.crop_height=16 --set input.crop_width=64 \
		--set input.grayscale=true --set input.local_contrast_px=5 --set model.first_stride=1 --no-progress

demo-model: demo-model-train
	mkdir -p data/demo
	cp $(DEMO_MODEL_OUT)/mixture.pt $(DEMO_MODEL_OUT)/mixture.json data/demo/

# The benchmark scripts of docs/results.md, each with its documented defaults (minutes on 2 cores).
bench: venv
	OMP_NUM_THREADS=1 $(BIN)/python pipelines/bench_io.py
	OMP_NUM_THREADS=1 $(BIN)/python pipelines/bench_odometry.py
	OMP_NUM_THREADS=1 $(BIN)/python pipelines/bench_backend.py
	$(BIN)/python pipelines/bench_render.py
	$(BIN)/python pipelines/bench_regressor.py --threads 2
	$(BIN)/python pipelines/bench_sweep.py --out out/bench_sweep

# Re-resolve both locks from pyproject.toml (the registry's newest versions within its ranges).
lock:
	test -x $(LOCK_VENV)/bin/pip-compile || ($(PYTHON) -m venv $(LOCK_VENV) && \
		$(LOCK_VENV)/bin/pip install -q $(PIP_TOOLS))
	$(COMPILE) --extra dev --unsafe-package torch -c requirements/torch.txt \
		-o $(DEV_LOCK) pyproject.toml requirements/build.in
	$(COMPILE) --extra dev --extra vision --unsafe-package torch --unsafe-package torchvision \
		-c requirements/torch-vision.txt -o $(VISION_LOCK) pyproject.toml requirements/build.in

# A fresh clone of HEAD with fresh virtual environments from the lock: `make demo` and `make test`.
fresh-check:
	bash .ci/fresh-check

clean:
	rm -rf out .mypy_cache .ruff_cache .pytest_cache
