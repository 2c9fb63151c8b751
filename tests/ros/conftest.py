"""The ROS node's tests. ``ros``-marked tests need ROS 1 (Debian's ros-core & co.) and are
required: without ROS they fail, saying what to install. Only GRAPHLOC_ROS_TESTS=0 skips
them (a developer machine without ROS), visibly, with that reason."""

from __future__ import annotations

import os

import pytest

SKIP = os.environ.get("GRAPHLOC_ROS_TESTS", "1") == "0"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "ros: needs a ROS 1 installation (GRAPHLOC_ROS_TESTS=0 "
                            "skips)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not SKIP:
        return
    skip = pytest.mark.skip(reason="GRAPHLOC_ROS_TESTS=0: ROS 1 node tests skipped on request")
    for item in items:
        if item.get_closest_marker("ros") is not None:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def ros() -> None:
    """Make rospy importable (Debian's packages) or fail naming what to install."""
    from graphloc.ros import ensure_ros

    ensure_ros()
