"""ament_python package of the ROS 2 bridge (colcon build). The SDK comes from clients/python:
pip install it into the Python that runs ROS 2 (it needs httpx and pydantic only)."""

from setuptools import setup

setup(
    name="scenepolicy_ros2",
    version="0.1.0",
    packages=["scenepolicy_ros2"],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/scenepolicy_ros2"]),
        ("share/scenepolicy_ros2", ["package.xml"]),
    ],
    install_requires=["setuptools", "scenepolicy-client"],
    entry_points={"console_scripts": ["scenepolicy_node = scenepolicy_ros2.node:main"]},
)
