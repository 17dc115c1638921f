# The two commands of the README: `make demo` and `make test`. Both set up .venv from nothing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DATA ?= data/homes
# the photos: $PLACES5 when set, ../shared/data/places5 where the development machines keep them, else
# data/places5, which `make places5` builds (scenepolicy/data/places.py holds the same rule)
PLACES ?= $(or $(PLACES5),$(shell test -d ../shared/data/places5 && echo ../shared/data/places5 || echo data/places5))
export OMP_NUM_THREADS ?= 2

IMAGE ?= scenepolicy

.PHONY: demo test soak venv data places5 models serve bench clean image image-test image-test-arm64 fleet-test cluster-test reproduce ros2-test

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

# the photos from their public source (README: Photos) into $PLACES5 or data/places5, each checked
# against scenepolicy/data/places5_manifest.csv: PLACES5_SOURCE=clone URL or local clone;
# PLACES5_COMMIT=another commit of a mirror (default: the pinned one)
places5: $(STAMP)
	$(BIN)/scenepolicy data places5 --source "$(PLACES5_SOURCE)" $(if $(PLACES5_COMMIT),--commit $(PLACES5_COMMIT))

demo: $(STAMP)
	$(BIN)/python scripts/demo.py

models: $(STAMP)
	bash scripts/make_models.sh

# speed figures of BENCHMARKS.md: node cost by stage, then the service under load and the limits beside
# it (29 min in a fresh clone on the shared 2-core machine), each step's time and the total (bench/run_all.py). BENCH_OUT=docs/bench rewrites the published
# figures' files; by default they go to runs/bench.
BENCH_OUT ?= runs/bench
bench: $(STAMP)
	$(BIN)/python bench/run_all.py --out $(BENCH_OUT)

# Table II at one panel density on the shipped bundle from a clone (no `make models`), printed beside
# RESULTS.md's figures (scripts/reproduce.py; REPRODUCE_ARGS="--density 0.6" for another density)
reproduce: $(STAMP)
	$(BIN)/python scripts/reproduce.py $(REPRODUCE_ARGS)

serve: $(STAMP)
	$(BIN)/scenepolicy serve --bundle models/default

# The service image (no torch). BASE=... picks the base image (default: the Dockerfile's).
image:
	docker build $(if $(BASE),--build-arg BASE=$(BASE)) -t $(IMAGE) .

# Build on a local Debian base when no registry answers, run it, check it (scripts/image_test.sh);
# then the Jetson build path (ORT_PREINSTALLED=1) on that base with onnxruntime installed system-wide.
image-test: $(STAMP)
	bash scripts/image_test.sh
	bash scripts/image_test.sh --ort-preinstalled

# The same for linux/arm64 under qemu emulation (needs qemu-user-static and binfmt-support).
image-test-arm64: $(STAMP)
	bash scripts/image_test.sh --arch arm64

# The fleet of deploy/compose.yaml run for real: 3 replicas + HAProxy + Redis, 16 robots, a replica
# killed and Redis restarted during the replay (scripts/fleet_test.sh).
fleet-test: $(STAMP)
	bash scripts/fleet_test.sh

# The session store on a local Redis Cluster (3 primaries, 3 replicas), a primary killed mid-load
# (tests/test_redis_cluster.py; about a minute).
cluster-test: $(STAMP)
	$(BIN)/python -m pytest -q tests/test_redis_cluster.py

# The ROS 2 node run for real: built by colcon, started by its launch file under launch's
# LaunchService against a real server and a simulated robot (scripts/ros2_test.sh, tests/ros2_live.py).
# Uses the ROS 2 installation it finds (AMENT_PREFIX_PATH, /opt/ros/<distro>), else builds .venv-ros once
# from ../shared/ros2 or $$ROS2_SRC (about 5 min on 2 cores; reused while its sources are unchanged).
ros2-test: $(STAMP)
	bash scripts/ros2_test.sh

clean:
	rm -rf $(VENV) .venv-ros .pytest_cache
