"""The ROS node's tests. ``ros``-marked tests need ROS 1 (Debian's ros-core & co.), which
``make test`` installs when it runs as root on Debian. Where ROS 1 is not there, they are
skipped, and pytest's summary says why and how to get it.

GRAPHLOC_ROS_TESTS: unset, run them when ROS 1 is installed and skip them otherwise; ``0``,
skip them; ``1``, require them (without ROS they fail, saying what to install).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

MODE = os.environ.get("GRAPHLOC_ROS_TESTS", "")
DEBS = ("ros-core python3-nav-msgs python3-sensor-msgs python3-geometry-msgs python3-tf2-ros "
        "python3-tf2-msgs python3-diagnostic-msgs")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "ros: needs a ROS 1 installation (skipped without one; "
                            "GRAPHLOC_ROS_TESTS=1 requires it, =0 skips)")


def ros_missing() -> str | None:
    """Why ROS 1 cannot be used here (and how to get it), or None when it can."""
    # In a child interpreter: ensure_ros() extends sys.path, which must not leak into the
    # rest of the session's tests.
    probe = subprocess.run(
        [sys.executable, "-c", "from graphloc.ros import ensure_ros; ensure_ros()"],
        capture_output=True, text=True, timeout=60,
    )
    if probe.returncode == 0 and shutil.which("roscore"):
        return None
    what = "roscore is not on PATH" if probe.returncode == 0 else "rospy/tf2_ros not importable"
    if not Path("/etc/debian_version").is_file():
        return (f"ROS 1 not installed ({what}); not Debian, so `make test` cannot install it: "
                "install ROS 1 and set GRAPHLOC_ROS_PYTHONPATH to its site-packages")
    if os.geteuid() != 0:
        return (f"ROS 1 not installed ({what}); not root, so `make test` cannot install it: "
                f"run `sudo make test`, or `sudo apt-get install {DEBS}`")
    return (f"ROS 1 not installed ({what}); `make test` installs it here (root on Debian), "
            f"unless apt-get fails (its output says why): apt-get install {DEBS}")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    ros_items = [item for item in items if item.get_closest_marker("ros") is not None]
    if not ros_items or MODE == "1":  # required: the `ros` fixture fails if ROS is missing
        return
    reason = ("GRAPHLOC_ROS_TESTS=0: ROS 1 node tests skipped on request" if MODE == "0"
              else ros_missing())
    if reason is None:
        return
    skip = pytest.mark.skip(reason=reason)
    for item in ros_items:
        item.add_marker(skip)


@pytest.fixture(scope="session")
def ros() -> None:
    """Make rospy importable (Debian's packages) or fail naming what to install."""
    from graphloc.ros import ensure_ros

    ensure_ros()
