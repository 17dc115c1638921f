"""ament_python package of the ROS 2 bridge (colcon build). The SDK (clients/python, httpx +
pydantic 2) is installed into the Python that runs the node: see README.md."""

from glob import glob

from setuptools import setup

PACKAGE = "scenepolicy_ros2"

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools", "scenepolicy-client"],
    zip_safe=True,
    entry_points={"console_scripts": ["scenepolicy_node = scenepolicy_ros2.node:main"]},
)
