"""The ROS 2 node's tests need the optional ``cyclonedds`` package (graphloc[ros2]); without
it every test here is skipped with that reason (``make test`` installs it). The test
modules import graphloc's ROS 2 modules inside their fixtures, so collecting them does not
need the package."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
HAVE_CYCLONEDDS = importlib.util.find_spec("cyclonedds") is not None
REASON = ("cyclonedds is not installed (pip install 'graphloc[ros2]'): ROS 2 node tests "
          "skipped")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if HAVE_CYCLONEDDS:
        return
    skip = pytest.mark.skip(reason=REASON)
    for item in items:
        if HERE in Path(item.fspath).resolve().parents:
            item.add_marker(skip)
