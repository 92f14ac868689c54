"""Suite-wide test ordering."""

from __future__ import annotations


def pytest_collection_modifyitems(items):
    """Longest first: the flagship, other slow tests, the ROS tests, the rest. Under
    pytest-xdist (``scripts/test`` runs two workers) the flagship starts at once and the
    other worker takes everything else."""
    def rank(item) -> int:
        if "test_flagship" in item.nodeid:
            return 0
        if item.get_closest_marker("slow"):
            return 1
        return 2 if item.nodeid.startswith("tests/ros/") else 3

    items.sort(key=rank)
