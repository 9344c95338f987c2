# `make run` and `make test` work from a fresh clone: they create .venv and install into it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench docs clean accel

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

# The compiled core (agents/accel.py): built unless the build of these sources exists,
# which accel decides (a digest of the sources), never a failing step.
accel: $(STAMP)
	$(BIN)/python -c 'import agents.accel; agents.accel.main()'

run: accel
	$(BIN)/swarm run circle --out runs/circle

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

test: lint accel
	$(BIN)/python -m pytest

bench: accel
	$(BIN)/swarm bench sim --out runs/bench
	$(BIN)/swarm bench bandwidth --robots 4,10,30 --triggers guarded,periodic --out runs/bench-bandwidth
	$(BIN)/swarm bench step --out runs/bench-step

docs: $(STAMP)  # the settings tables of docs/scenario.md, from the scenario schema
	$(BIN)/python -m sim.params --write docs/scenario.md

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
