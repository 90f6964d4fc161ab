# Two-command setup: `make demo` and `make test` both go through `make setup`,
# which creates or refreshes .venv only when pyproject.toml changed.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

DETECT_VENV := .venv-detect
DETECT_STAMP := $(DETECT_VENV)/.installed

.PHONY: setup demo test test-all bench clean detect-setup

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# The CPU build of torch lies on local disk: install it first so no CUDA build is pulled.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(STAMP)

demo: setup
	$(BIN)/freecap demo --out demo_out

test: setup
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest -q

test-all: setup
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest -q -m ''

# Optional 2D detector for `freecap detect2d`: mediapipe==0.10.21 pins numpy<2, so it gets
# its own venv; freecap-graph goes in without its dependencies (detect2d needs only numpy,
# OpenCV from mediapipe, pyyaml and scipy).
detect-setup: $(DETECT_STAMP)

$(DETECT_STAMP): pyproject.toml
	@test -x $(DETECT_VENV)/bin/python || $(PY) -m venv $(DETECT_VENV)
	$(DETECT_VENV)/bin/python -m pip install -q --upgrade pip
	$(DETECT_VENV)/bin/python -m pip install -q 'mediapipe==0.10.21' pyyaml scipy
	$(DETECT_VENV)/bin/python -m pip install -q --no-deps -e .
	@touch $(DETECT_STAMP)

clean:
	rm -rf $(VENV) $(DETECT_VENV) demo_out
