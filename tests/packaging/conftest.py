"""The packaging tests that start node processes use the ROS test sandbox of tests/ros."""

from tests.ros.conftest import ros  # noqa: F401 - the `ros` fixture
