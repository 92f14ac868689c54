"""setuptools entry point: the metadata is in setup.cfg; this adds what ROS needs.

On a ROS 2 install, `colcon build` runs this file (as `python setup.py egg_info build install`)
with the system's setuptools: 68.1 on Ubuntu 24.04. It adds what ament needs beyond the Python
package: the package marker, package.xml, the launch file, parameter files and SROS2 policy, and the
`lib/ros2_pilco/<node>` executables that `ros2 run ros2_pilco <node>` looks for
(resource/nodes/*; `#!/usr/bin/env python3`, so the learner runs in the Python environment that
has JAX when one is active). The `ros2-pilco` console scripts go to `bin/`.
"""

from glob import glob

import setuptools
from setuptools import setup

PACKAGE = "ros2_pilco"
LICENSE = "Apache-2.0"
# here, not in setup.cfg: from there setuptools 68 makes it an object colcon cannot read back
PYTHON_REQUIRES = ">=3.10"


def license_metadata() -> dict[str, str]:
    """setuptools >= 77 takes the SPDX expression (PEP 639); older ones (68.1 on Ubuntu 24.04,
    which colcon uses) only the plain licence field."""
    major = int(setuptools.__version__.split(".")[0])
    return {"license_expression": LICENSE} if major >= 77 else {"license": LICENSE}


setup(
    **license_metadata(),
    python_requires=PYTHON_REQUIRES,
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config", glob("ros2_pilco/config/*.yaml")),
        (f"share/{PACKAGE}/security", glob("security/*.xml")),  # the SROS2 policy (docs/network.md)
        (f"lib/{PACKAGE}", glob("resource/nodes/*")),
    ],
)
