#!/usr/bin/env bash
# The Python environment that runs the ROS 2 node's live test (make ros2-test), printed as the path
# of a file to source.
#   - A ROS 2 installation already in the environment (AMENT_PREFIX_PATH set, e.g. by sourcing
#     /opt/ros/<distro>/setup.bash) or one in /opt/ros/<distro>: .venv-ros is a virtualenv over its
#     Python (--system-site-packages), as ROS 2 documents for packages it does not ship.
#   - Otherwise .venv-ros is built from the ROS 2 sources in $ROS2_SRC (default ../shared/ros2:
#     rclpy and the message packages as wheels, the rest built by its build-env.sh).
# Either way colcon (colcon-core, colcon-ros, colcon-python-setup-py), pytest and the SDK
# (clients/python) go into .venv-ros. It is kept apart from .venv: the ROS wheels install a
# start-up hook that sets library paths in every interpreter of their environment. It is rebuilt
# only when its inputs change (a stamp keyed on their hash).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
V="$ROOT/.venv-ros"
say() { echo "ros2_env.sh: $*" >&2; }
# what the test adds to the ROS 2 environment (the SDK editable: the checkout's own code runs)
EXTRA=(colcon-core colcon-ros colcon-python-setup-py pytest Pillow -e "$ROOT/clients/python")

ros_setup=
if [ -n "${AMENT_PREFIX_PATH:-}" ] && [ "${AMENT_PREFIX_PATH%%:*}" != "$V" ]; then   # (not .venv-ros's own)
  ros_setup=environment
else
  for d in /opt/ros/*/; do [ -f "$d/setup.bash" ] && ros_setup="$d/setup.bash"; done
fi
if [ -n "$ros_setup" ]; then
  if [ "$ros_setup" != environment ]; then
    set +u; source "$ros_setup"; set -u
  fi
  say "using the ROS 2 installation in the environment (AMENT_PREFIX_PATH=$AMENT_PREFIX_PATH)"
  base_key="ros: $ros_setup ${AMENT_PREFIX_PATH:-}"
  sources_key=$base_key
else
  SRC=${ROS2_SRC:-$ROOT/../shared/ros2}
  [ -f "$SRC/build-env.sh" ] || { say "no ROS 2 installation (AMENT_PREFIX_PATH unset, no /opt/ros/<distro>) and no $SRC/build-env.sh: source a ROS 2 setup.bash or set ROS2_SRC"; exit 2; }
  SRC=$(cd "$SRC" && pwd)
  sources_key=$(cd "$SRC" && find -L . -type f -print0 | sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1)
fi
# the ROS 2 part is keyed on its sources and on this script, less the EXTRA line (changing what goes
# on top reinstalls that alone)
base_key=$({ echo "$sources_key"; grep -v '^EXTRA=' "$0"; } | sha256sum | cut -d' ' -f1)
# two stamps: the ROS 2 part (minutes to build) and what goes on top (seconds)
extra_key=$({ echo "${EXTRA[*]}"; sha256sum "$ROOT/clients/python/pyproject.toml"; } | sha256sum | cut -d' ' -f1)

if [ -f "$V/.stamp-ros" ] && [ "$(cat "$V/.stamp-ros")" = "$base_key" ]; then
  say "$V is current"
else
  t0=$(date +%s)
  rm -rf "$V"
  if [ -n "$ros_setup" ]; then
    python3 -m venv --system-site-packages "$V"
    # the installation's own environment, then this virtualenv's Python first
    { [ "$ros_setup" = environment ] || echo "source '$ros_setup'"
      echo "export PATH=\"$V/bin:\$PATH\""; } > "$V/ros-env.sh"
  else
    for tool in cmake g++ make; do command -v $tool >/dev/null || { say "$tool not found (apt-get install -y cmake g++ make)"; exit 2; }; done
    say "building $V from $SRC (about 5-7 minutes on 2 cores)"
    bash "$SRC/build-env.sh" "$V" >&2
  fi
  echo "$base_key" > "$V/.stamp-ros"
  say "$V: ROS 2 part ready in $(( $(date +%s) - t0 )) s"
fi
if [ ! -f "$V/.stamp-extra" ] || [ "$(cat "$V/.stamp-extra")" != "$extra_key" ]; then
  "$V/bin/pip" install -q "${EXTRA[@]}" >"$V/pip-extra.log" 2>&1 || true
  "$V/bin/python" -c "import colcon_core, colcon_ros, colcon_python_setup_py, pytest, PIL, scenepolicy_client" ||
    { tail -n 30 "$V/pip-extra.log" >&2; say "$V lacks colcon, pytest, Pillow or the SDK (pip's output above)"; exit 1; }
  echo "$extra_key" > "$V/.stamp-extra"
fi
echo "$V/ros-env.sh"
