"""One summary shape for both families (graphloc.counts): the EKF and the smoother, on the
same real measurements, say the same things under the same names, and their counts add up
against the measurements handed to them (counted here, by hand)."""

from __future__ import annotations

import dataclasses
from collections import Counter

import pytest

from graphloc.counts import Reason
from graphloc.estimator import make_estimator
from graphloc.pipeline import run_estimator

SHARED = {"estimator", "sensors", "alignment", "warnings"}
PER_SENSOR = {"messages", "fused", "fused_by_part", "rejected_by_gate",
              "let_in_after_gate_rejected_all", "skipped"}


@pytest.fixture(scope="module")
def first_minute(husky_stream):
    """husky_bag1's first 60 s with /fix, and one message of a sensor nobody configured."""
    stream, measurements = husky_stream
    t0 = measurements[0].t
    ms = [m for m in measurements if m.t < t0 + 60.0]
    stranger = dataclasses.replace(ms[100], sensor="not_configured")
    return stream, ms[:200] + [stranger] + ms[200:]


@pytest.mark.parametrize("name", ["ekf", "isam2"])
def test_both_families_summarize_in_one_shape(first_minute, name):
    stream, ms = first_minute
    run = run_estimator(ms, make_estimator(name, stream.config, stream.frames))
    s = run.summary["estimator_summary"]
    assert SHARED <= set(s) and s["estimator"] == name
    handed = Counter(m.sensor for m in ms)
    for sensor, n in handed.items():
        d = s["sensors"][sensor]
        assert PER_SENSOR <= set(d), sensor
        assert d["messages"] == n, sensor
        assert d["fused"] == sum(d["fused_by_part"].values())
        assert set(d["skipped"]) <= {r.value for r in Reason}
    assert s["sensors"]["not_configured"]["skipped"] == {"unknown_sensor": 1}
    assert s["sensors"]["not_configured"]["fused"] == 0
    gnss = next(x.name for x in stream.config.sensors if x.kind == "gnss")
    fix = s["sensors"][gnss]
    # Every fix is either fused as a "gnss" part or turned away by the gate (start-up's
    # fixes, held before the first keyframe, are the graph's only other fate).
    assert fix["fused_by_part"].get("gnss", 0) + fix["rejected_by_gate"] \
        + fix.get("buffered_before_startup", 0) >= handed[gnss] - 1
    assert fix["fused_by_part"]["gnss"] > handed[gnss] // 2
    assert "innovations" in fix  # both families keep the fixes' NIS per sensor
    timing = run.summary["timing"]
    assert timing["real_time_factor"] > 0 and timing["latency"]["count"] == len(run.online)
