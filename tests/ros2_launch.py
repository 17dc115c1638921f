"""Run a package's launch file under launch's LaunchService, as ``ros2 launch --noninteractive
PACKAGE FILE name:=value ...`` does (the ros2 command line is not part of the test environment):

    python tests/ros2_launch.py scenepolicy_ros2 scenepolicy.launch.py params_file:=/path/p.yaml

The package is found through the ament index (AMENT_PREFIX_PATH, set by the colcon install's
setup script). Non-interactive: a SIGINT to this process is passed on to the launched processes,
as launch does when no terminal sends it to the whole process group.
"""

from __future__ import annotations

import os
import sys


def main(argv: list[str]) -> int:
    if len(argv) < 2 or any(":=" not in a for a in argv[2:]):
        print("usage: ros2_launch.py PACKAGE LAUNCH_FILE [name:=value ...]", file=sys.stderr)
        return 2
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    from launch import LaunchService
    from launch.actions import IncludeLaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource

    package, launch_file, *args = argv
    try:
        share = get_package_share_directory(package)
    except PackageNotFoundError:
        print(f"ros2_launch.py: package {package!r} not found: source the workspace's install/setup.sh", file=sys.stderr)
        return 2
    path = os.path.join(share, "launch", launch_file)
    service = LaunchService(argv=args, noninteractive=True)
    service.include_launch_description(IncludeLaunchDescription(
        PythonLaunchDescriptionSource(path), launch_arguments=[tuple(a.split(":=", 1)) for a in args]))
    return service.run()


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
