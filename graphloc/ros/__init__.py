"""graphloc as a live ROS 1 node, in place of robot_localization's ekf_node.

Nothing else in graphloc imports this package: ROS stays optional. ``ensure_ros()`` makes
Debian's ROS 1 Python packages importable from graphloc's own interpreter by appending
their directory to ``sys.path`` (appended, so the venv's numpy, yaml, ... keep winning),
and is called only by the modules of this package that need rospy.
"""

from __future__ import annotations

import os
import sys

from graphloc.errors import GraphlocError

# Where Debian's python3-rospy & co. live; GRAPHLOC_ROS_PYTHONPATH overrides (os.pathsep list).
DEFAULT_ROS_PYTHONPATH = "/usr/lib/python3/dist-packages"


def ensure_ros() -> None:
    """Make ``import rospy`` work, or raise a GraphlocError saying how to get it."""
    try:
        import rospy  # noqa: F401
        return
    except ImportError:
        pass
    extra = os.environ.get("GRAPHLOC_ROS_PYTHONPATH", DEFAULT_ROS_PYTHONPATH)
    for p in extra.split(os.pathsep):
        if p and p not in sys.path:
            sys.path.append(p)
    try:
        import rospy  # noqa: F401
        import tf2_ros  # noqa: F401
    except ImportError as exc:
        raise GraphlocError(
            f"ROS 1 is not importable from Python {sys.version.split()[0]} ({exc}); install "
            "it (Debian: apt-get install ros-core python3-tf2-ros python3-nav-msgs "
            "python3-sensor-msgs python3-geometry-msgs python3-diagnostic-msgs) or point "
            "GRAPHLOC_ROS_PYTHONPATH at its site-packages; its compiled modules need the "
            "same Python minor version"
        ) from None
