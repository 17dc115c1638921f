# The two commands of the README: `make demo` and `make test`. Both set up .venv from nothing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DATA ?= data/homes
PLACES ?= ../shared/data/places5
export OMP_NUM_THREADS ?= 2

.PHONY: demo test soak venv data models serve clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(STAMP): pyproject.toml clients/python/pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[serve,train,dev]' -e clients/python
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

# about 10 minutes (SOAK_SECONDS=600): load at a steady rate with faults on a schedule (scripts/soak.py)
SOAK_SECONDS ?= 600
soak: $(STAMP)
	$(BIN)/python scripts/soak.py --seconds $(SOAK_SECONDS)

data: $(STAMP)
	$(BIN)/scenepolicy sim generate --split default --photos $(PLACES) --out $(DATA)

demo: $(STAMP)
	$(BIN)/python scripts/demo.py

models: $(STAMP)
	bash scripts/make_models.sh

serve: $(STAMP)
	$(BIN)/scenepolicy serve --bundle models/default

clean:
	rm -rf $(VENV) .pytest_cache
