#!/usr/bin/env bash
# Build the service image and check it the way a robot uses it (`make image-test`):
#
#   bash scripts/image_test.sh [--arch amd64|arm64] [--fresh] [--ort-preinstalled]
#
# 1. base: $BASE when given; else the Dockerfile's default base when a registry gives it; else a
#    Debian bookworm + python3 base made here with debootstrap (scripts/image_base.sh, cached).
# 2. build (`docker build --platform linux/ARCH`); prints the build time and the image size.
# 3. run it with a non-default port (`... IMAGE --port 9000`), wait for /readyz, then
#    scripts/image_smoke.py posts real frames and checks the answers against the same bundle
#    served from this checkout; checks the user is not root, torch is absent, the healthcheck
#    turns healthy, and `docker stop` ends the service cleanly (exit 0, no SIGKILL).
# --fresh: from nothing (no cached base, `docker build --no-cache`). --arch arm64 runs the arm64
# image under qemu emulation (qemu-user-static + binfmt-support; QEMU_CPU, when set, is passed to
# the emulated containers). --ort-preinstalled: the Jetson build path on a stand-in base: onnxruntime
# installed system-wide on the base (deploy/ort-preinstalled-base.Dockerfile), the image built with
# --build-arg ORT_PREINSTALLED=1, and checked to import that onnxruntime and the numpy of
# deploy/requirements-ort-preinstalled.txt. Exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
ARCH=$(dpkg --print-architecture 2>/dev/null || echo amd64)
FRESH=0
ORT_PREINSTALLED=0
while [ $# -gt 0 ]; do
  case "$1" in
    --arch) ARCH=$2; shift 2;;
    --arch=*) ARCH=${1#--arch=}; shift;;
    --fresh) FRESH=1; shift;;
    --ort-preinstalled) ORT_PREINSTALLED=1; shift;;
    *) echo "image_test.sh: unknown argument '$1' (use --arch amd64|arm64, --fresh, --ort-preinstalled)" >&2; exit 2;;
  esac
done
PY=${PY:-.venv/bin/python}
VARIANT=$ARCH
[ "$ORT_PREINSTALLED" = 1 ] && VARIANT=$ARCH-ort-preinstalled
TAG=${IMAGE_TAG:-scenepolicy:test-$VARIANT}
PORT=9000                       # not the default 8000: the healthcheck must follow --port
NAME=scenepolicy-image-test-$VARIANT-$$
READY_TIMEOUT=${READY_TIMEOUT:-120}
[ "$ARCH" = arm64 ] && READY_TIMEOUT=${READY_TIMEOUT_ARM64:-600}
DEFAULT_BASE=$(sed -n 's/^ARG BASE=//p' Dockerfile)
t_start=$(date +%s)
fail() { echo "image_test.sh: FAIL: $*" >&2; exit 1; }
step() { echo "== $*"; }
secs() { echo $(( $(date +%s) - $1 )); }
# every container of the test runs on the image's platform; under emulation with QEMU_CPU if set
RUN_ARGS=(--platform "linux/$ARCH")
[ -n "${QEMU_CPU:-}" ] && RUN_ARGS+=(-e "QEMU_CPU=$QEMU_CPU")

command -v docker >/dev/null || fail "docker not found: apt-get install -y docker.io, then start dockerd"
docker info >/dev/null 2>&1 || fail "the docker daemon does not answer: start it (dockerd as root)"
[ -x "$PY" ] || fail "$PY not found: run make venv (the smoke test compares with the checkout's service)"
[ -f models/default/manifest.json ] || fail "models/default/manifest.json missing: the image serves models/default (make models)"

cleanup() { docker rm -f "$NAME" >/dev/null 2>&1 || true; }
trap cleanup EXIT

# --- 1. base ----------------------------------------------------------------------------------
t0=$(date +%s)
if [ -n "${BASE:-}" ]; then
  base=$BASE
  step "base: $base (from BASE)"
elif [ "$ARCH" = "$(dpkg --print-architecture 2>/dev/null || echo amd64)" ] && [ "$FRESH" = 0 ] \
     && { docker image inspect "$DEFAULT_BASE" >/dev/null 2>&1 || timeout 120 docker pull -q "$DEFAULT_BASE" >/dev/null 2>&1; }; then
  base=$DEFAULT_BASE
  step "base: $base (the Dockerfile's default)"
else
  step "base: no registry gives $DEFAULT_BASE (or --fresh/--arch): local Debian bookworm base"
  base=$(IMAGE_BASE_FRESH=$FRESH bash scripts/image_base.sh "$ARCH") || fail "no base image (scripts/image_base.sh said why above)"
fi
if [ "$ORT_PREINSTALLED" = 1 ]; then
  standin=scenepolicy-base:ort-preinstalled-$ARCH
  step "docker build -f deploy/ort-preinstalled-base.Dockerfile (onnxruntime system-wide on $base) -t $standin deploy"
  DOCKER_BUILDKIT=0 docker build -q --platform "linux/$ARCH" --build-arg "BASE=$base" -f deploy/ort-preinstalled-base.Dockerfile \
      -t "$standin" deploy >/tmp/scenepolicy-image-base.$$ 2>&1 \
    || { tail -n 30 /tmp/scenepolicy-image-base.$$ >&2; rm -f /tmp/scenepolicy-image-base.$$; fail "the base with onnxruntime preinstalled did not build (output above)"; }
  rm -f /tmp/scenepolicy-image-base.$$
  base=$standin
fi
echo "base ready in $(secs "$t0") s"

# --- 2. build ---------------------------------------------------------------------------------
t0=$(date +%s)
build_args=(--platform "linux/$ARCH" --build-arg "BASE=$base" -t "$TAG")
[ "$ORT_PREINSTALLED" = 1 ] && build_args+=(--build-arg ORT_PREINSTALLED=1)
[ "$FRESH" = 1 ] && build_args+=(--no-cache)
step "docker build ${build_args[*]} ."
DOCKER_BUILDKIT=0 docker build -q "${build_args[@]}" . >/tmp/scenepolicy-image-build.$$ 2>&1 \
  || { tail -n 30 /tmp/scenepolicy-image-build.$$ >&2; rm -f /tmp/scenepolicy-image-build.$$; fail "docker build failed (output above)"; }
rm -f /tmp/scenepolicy-image-build.$$
build_s=$(secs "$t0")
size=$(docker image inspect -f '{{.Size}}' "$TAG")
arch=$(docker image inspect -f '{{.Architecture}}' "$TAG")
[ "$arch" = "$ARCH" ] || fail "the image is $arch, expected $ARCH"
echo "built $TAG in $build_s s: $(( size / 1000000 )) MB ($arch, base $base $(( $(docker image inspect -f '{{.Size}}' "$base") / 1000000 )) MB)"

# --- 3. static checks -------------------------------------------------------------------------
user=$(docker image inspect -f '{{.Config.User}}' "$TAG")
[ -n "$user" ] && [ "$user" != root ] && [ "$user" != 0 ] || fail "the image runs as '${user:-root}', expected a non-root user"
uid=$(docker run --rm "${RUN_ARGS[@]}" --entrypoint id "$TAG" -u)
[ "$uid" != 0 ] || fail "the image's processes run as uid 0"
docker run --rm "${RUN_ARGS[@]}" --entrypoint python "$TAG" -c \
  "import importlib.util as u, sys; bad = [m for m in ('torch', 'torchvision', 'pip') if u.find_spec(m)]; sys.exit(f'in the image: {bad}' if bad else 0)" \
  || fail "the image carries packages it must not (above)"
echo "user $user (uid $uid); torch, torchvision and pip absent"
if [ "$ORT_PREINSTALLED" = 1 ]; then
  # the service imports the base's onnxruntime (not a wheel in /opt/venv) with the pinned numpy
  want_numpy=$(sed -n 's/^numpy==//p' deploy/requirements-ort-preinstalled.txt)
  docker run --rm "${RUN_ARGS[@]}" --entrypoint python "$TAG" -c "
import sys, numpy, onnxruntime
where = onnxruntime.__file__
print(f'onnxruntime {onnxruntime.__version__} from {where}, numpy {numpy.__version__} from {numpy.__file__}')
sys.exit(f'onnxruntime comes from the environment, not the base: {where}' if where.startswith('/opt/venv') else
         f'numpy {numpy.__version__}, expected $want_numpy' if numpy.__version__ != '$want_numpy' else 0)" \
    || fail "ORT_PREINSTALLED=1: the image does not use the base's onnxruntime with the pinned numpy (above)"
fi

# --- 4. run -----------------------------------------------------------------------------------
t0=$(date +%s)
docker run -d --name "$NAME" "${RUN_ARGS[@]}" -p "127.0.0.1::$PORT" "$TAG" --port "$PORT" >/dev/null
host_port=$(docker port "$NAME" "$PORT/tcp" | head -n 1 | sed 's/.*://')
URL=http://127.0.0.1:$host_port
step "started $NAME ($TAG --port $PORT) on $URL"
deadline=$(( $(date +%s) + READY_TIMEOUT ))
until "$PY" -c "import sys, urllib.request; sys.exit(urllib.request.urlopen('$URL/readyz', timeout=2).status != 200)" 2>/dev/null; do
  running=$(docker inspect -f '{{.State.Running}}' "$NAME" 2>/dev/null || echo false)
  if [ "$running" != true ]; then docker logs --tail 20 "$NAME" >&2 || true; fail "the container exited before it was ready (log above)"; fi
  if [ "$(date +%s)" -ge "$deadline" ]; then docker logs --tail 20 "$NAME" >&2; fail "not ready after $READY_TIMEOUT s (log above)"; fi
  sleep 1
done
echo "ready after $(secs "$t0") s"
# arm64: another onnxruntime release (deploy/requirements-onnxruntime.txt) on other CPU kernels than
# the checkout's, so the same decisions and labels, and Q values and probabilities within
# SMOKE_TOLERANCE (the largest difference is printed)
smoke_args=()
[ "$ARCH" = arm64 ] && smoke_args=(--tolerance "${SMOKE_TOLERANCE:-0.05}")
"$PY" scripts/image_smoke.py "$URL" --bundle models/default "${smoke_args[@]}" || { docker logs --tail 20 "$NAME" >&2; fail "the smoke test failed (above)"; }

# healthcheck: the image's own HEALTHCHECK, on port $PORT; interval 10 s, so healthy within ~15 s
deadline=$(( $(date +%s) + 60 ))
while :; do
  health=$(docker inspect -f '{{.State.Health.Status}}' "$NAME")
  [ "$health" = healthy ] && break
  if [ "$health" = unhealthy ] || [ "$(date +%s)" -ge "$deadline" ]; then
    docker inspect -f '{{range .State.Health.Log}}{{.Output}}{{end}}' "$NAME" >&2
    fail "healthcheck is '$health' with --port $PORT (its output above)"
  fi
  sleep 1
done
echo "healthcheck: $health ($(docker inspect -f '{{range .State.Health.Log}}{{println .Output}}{{end}}' "$NAME" | grep -m 1 .))"

# docker stop: SIGTERM, uvicorn drains and exits 0 well before docker's 10 s SIGKILL
t0=$(date +%s)
docker stop "$NAME" >/dev/null
stop_s=$(secs "$t0")
code=$(docker inspect -f '{{.State.ExitCode}}' "$NAME")
[ "$code" = 0 ] || { docker logs --tail 10 "$NAME" >&2; fail "docker stop: the service exited with $code (137 = killed after the timeout)"; }
docker logs "$NAME" 2>&1 | grep -q "Finished server process" || fail "docker stop: no clean uvicorn shutdown in the log"
[ "$stop_s" -lt 10 ] || fail "docker stop took $stop_s s (SIGTERM not handled?)"
echo "docker stop: exit 0 after $stop_s s, clean shutdown logged"

echo "image-test passed: $TAG ($ARCH${QEMU_CPU:+, QEMU_CPU=$QEMU_CPU}), $(( size / 1000000 )) MB, build $build_s s, total $(secs "$t_start") s"
