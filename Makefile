# Two entry points for a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint format clean install

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# torch is pinned explicitly: 2.13.0 is a local CPU build here; an unpinned torch pulls a CUDA build.
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[train,dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/ugv-stack demo --out runs/demo

test: $(STAMP)
	$(BIN)/ruff check ugv_stack sim tests
	$(BIN)/ruff format --check ugv_stack sim tests
	$(BIN)/python -m pytest -q -p no:cacheprovider

lint: $(STAMP)
	$(BIN)/ruff check ugv_stack sim tests

format: $(STAMP)
	$(BIN)/ruff format ugv_stack sim tests
	$(BIN)/ruff check --fix ugv_stack sim tests

clean:
	rm -rf runs/demo .pytest_cache
