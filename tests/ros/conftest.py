"""Fixtures for tests that run real ROS 2 nodes in real processes over DDS."""

from __future__ import annotations

import pytest

from tests.ros.harness import RosSandbox, allocate_domain_id, ros_environment


@pytest.fixture
def ros(tmp_path, monkeypatch):
    """An isolated ROS world for one test; all its node processes are stopped at the end."""
    domain = allocate_domain_id()
    env = ros_environment(tmp_path, domain)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR", "ROS_HOME", "AMENT_PREFIX_PATH"):
        monkeypatch.setenv(key, env[key])
    sandbox = RosSandbox(tmp=tmp_path, domain_id=domain, env=env)
    try:
        yield sandbox
    finally:
        sandbox.stop_all()
        sandbox.close()


def pytest_collection_modifyitems(items):
    for item in items:
        if "tests/ros/" in str(item.fspath):
            item.add_marker(pytest.mark.ros)
