# The two commands of the README: `make demo` and `make test`. Both set up .venv from nothing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DATA ?= data/homes
PLACES ?= ../shared/data/places5
export OMP_NUM_THREADS ?= 2

IMAGE ?= scenepolicy

.PHONY: demo test soak venv data models serve bench clean image image-test image-test-arm64 fleet-test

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

# about 10 minutes (SOAK_SECONDS=600): load at a steady rate with faults on a schedule, hostile clients
# at the caps among them (scripts/soak.py)
SOAK_SECONDS ?= 600
soak: $(STAMP)
	$(BIN)/python scripts/soak.py --seconds $(SOAK_SECONDS)

# the hostile-client attacks at the default caps: 20,000 idle connections, 1,000 slowloris, 24 stalled
# 8 MB uploads, with /healthz and a robot timed during each (scripts/hostile_probe.py, about 2 min)
.PHONY: hostile-probe
hostile-probe: $(STAMP)
	$(BIN)/python scripts/hostile_probe.py

data: $(STAMP)
	$(BIN)/scenepolicy sim generate --split default --photos $(PLACES) --out $(DATA)

demo: $(STAMP)
	$(BIN)/python scripts/demo.py

models: $(STAMP)
	bash scripts/make_models.sh

# speed figures of BENCHMARKS.md: node cost by stage, then the service under load (about 20 min)
bench: $(STAMP)
	mkdir -p docs/bench
	$(BIN)/python bench/node_cost.py --out docs/bench/node_cost.json
	$(BIN)/python bench/micro_batching.py --out docs/bench/micro_batching.json
	$(BIN)/python bench/scaling.py --out docs/bench
	$(BIN)/python bench/service_load.py --robots 16 --rate 2 --seconds 30 --store memory
	$(BIN)/python bench/service_load.py --robots 16 --rate 2 --seconds 30 --store redis

serve: $(STAMP)
	$(BIN)/scenepolicy serve --bundle models/default

# The service image (no torch). BASE=... picks the base image (default: the Dockerfile's).
image:
	docker build $(if $(BASE),--build-arg BASE=$(BASE)) -t $(IMAGE) .

# Build on a local Debian base when no registry answers, run it, check it (scripts/image_test.sh).
image-test: $(STAMP)
	bash scripts/image_test.sh

# The same for linux/arm64 under qemu emulation (needs qemu-user-static and binfmt-support).
image-test-arm64: $(STAMP)
	bash scripts/image_test.sh --arch arm64

# The fleet of deploy/compose.yaml run for real: 3 replicas + HAProxy + Redis, 16 robots, a replica
# killed and Redis restarted during the replay (scripts/fleet_test.sh).
fleet-test: $(STAMP)
	bash scripts/fleet_test.sh

clean:
	rm -rf $(VENV) .pytest_cache
