"""colcon / ament_python shim: metadata lives in pyproject.toml.

On a real ROS 2 install, `colcon build` runs this file. It adds what ament
needs beyond the Python package: the package marker, package.xml, the launch
file and parameter files, and the `lib/ros2_pilco/<node>` executables that
`ros2 run ros2_pilco <node>` looks for.
"""

from glob import glob

from setuptools import setup

PACKAGE = "ros2_pilco"

setup(
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config", glob("ros2_pilco/config/*.yaml")),
        (f"lib/{PACKAGE}", glob("resource/nodes/*")),
    ],
)
