"""Fixtures of the fault suite: the base logs (husky_bag1 and a simulated drive) and the
fault matrix printed at the end of the session (see fault_helpers.py)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from fault_helpers import EXAMPLES, MATRIX, Log, husky_base, sim_base


@pytest.fixture(scope="session")
def husky_log() -> Log:
    return husky_base()


@pytest.fixture(scope="session")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Log:
    return sim_base(tmp_path_factory.mktemp("sim"))


@pytest.fixture(scope="session", params=["husky", "sim"])
def log(request) -> Log:
    return request.getfixturevalue(f"{request.param}_log")


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ARG001
    tr = terminalreporter
    for test, n in sorted(EXAMPLES.items()):
        tr.write_line(f"hypothesis: {test} ran {n} examples")
    if not MATRIX:
        return
    tr.section("fault matrix (survived; error after fault / clean, m)")
    for (logname, fault, est), row in sorted(MATRIX.items()):
        err = row.get("error_after")
        clean = row.get("clean_error")
        e = "" if err is None else f" err {err:.2f} vs clean {clean:.2f}"
        tr.write_line(f"{logname:6s} {fault:26s} {est:16s} {row['status']}{e}")
    # GRAPHLOC_FAULT_MATRIX=path.json also writes it, for the report.
    if not os.environ.get("GRAPHLOC_FAULT_MATRIX"):
        return
    path = Path(os.environ["GRAPHLOC_FAULT_MATRIX"])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"|".join(k): v for k, v in sorted(MATRIX.items())}, indent=1))
