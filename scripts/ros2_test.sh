#!/usr/bin/env bash
# make ros2-test: the ROS 2 node run for real. The ROS 2 environment (scripts/ros2_env.sh: an
# installation found, or .venv-ros built once), the package built the way a robot builds it
# (colcon build in a workspace of its own), then tests/ros2_live.py under real rclpy: a real
# `scenepolicy serve --bundle models/default` from .venv, the node started by its launch file,
# a simulated robot. Each step's time is printed.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"
# step LABEL COMMAND...: run it, print its time
step() { local label=$1 t0 rc; shift; t0=$(date +%s); set +e; "$@"; rc=$?; set -e; echo "ros2_test.sh: $label: $(( $(date +%s) - t0 )) s" >&2; return $rc; }

[ -x .venv/bin/scenepolicy ] || { echo "ros2_test.sh: .venv has no scenepolicy: run make venv first" >&2; exit 2; }
t0=$(date +%s)
env_file=$(step "ROS 2 environment" bash scripts/ros2_env.sh)
set +u; source "$env_file"; set -u

WS=$(mktemp -d "${TMPDIR:-/tmp}/scenepolicy-ros2-ws.XXXXXX")
trap 'rm -rf "$WS"' EXIT
mkdir -p "$WS/src"
# ROS2_PACKAGE: another copy of the package to test (default the checkout's clients/ros2)
PKG=$(cd "${ROS2_PACKAGE:-clients/ros2}" && pwd)
cp -r "$PKG" "$WS/src/scenepolicy_ros2"
build() { (cd "$WS" && python -m colcon build >"$WS/colcon.log" 2>&1) ||
  { tail -n 40 "$WS/colcon.log" >&2; echo "ros2_test.sh: colcon build failed (log above)" >&2; return 1; }; }
step "colcon build" build
set +u; source "$WS/install/local_setup.sh"; set -u

# isolation: a domain of its own, discovery on this machine only
export ROS_DOMAIN_ID=$(( RANDOM % 100 + 1 )) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export SCENEPOLICY_ROS2_INSTALL="$WS/install" SCENEPOLICY_ROS2_PACKAGE="$PKG" SCENEPOLICY_BIN="$ROOT/.venv/bin/scenepolicy" SCENEPOLICY_PYTHON="$ROOT/.venv/bin/python"
echo "ros2_test.sh: ROS_DOMAIN_ID=$ROS_DOMAIN_ID, package installed in $WS/install" >&2
rc=0
step "live test" python -m pytest -q -p no:cacheprovider --noconftest tests/ros2_live.py "$@" || rc=$?
echo "ros2_test.sh: exit $rc after $(( $(date +%s) - t0 )) s in all" >&2
exit $rc
