"""One measurement stream, every estimator: each reads the measurements it is given and
leaves them as they were. ``Experiment.compare`` hands the same list to each estimator in
turn, so a write into one message's arrays would change what the next one sees.

husky_bag1 with config/husky.yaml: robot_localization's own file fuses only the wheel
odometry's linear velocity, so the twist's angular axes are the unfused fields an
estimator could be tempted to zero in place.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools

import numpy as np
import pytest

from graphloc.distributed.grid import apply_overrides
from graphloc.estimator import ESTIMATORS, make_estimator
from graphloc.measurements import Odometry
from graphloc.sources import open_stream

# Of the log: the smoothers start from the GNSS track after ~7 s, and it turns in them.
SECONDS = 15.0
# batch_fixed_lag inverts its window's dense information at every keyframe: over the
# default window it takes 18 s for these 15 s; writes are what is tested, not the window.
BATCH_FIXED_LAG_WINDOW = 2.0


@pytest.fixture(scope="module")
def log(husky_bag, husky_config):
    """(frames, the first SECONDS of the log as read); tests take copies."""
    stream = open_stream(husky_bag, husky_config)
    ms = list(stream)
    return stream.frames, list(itertools.takewhile(lambda m: m.t <= ms[0].t + SECONDS, ms))


def _arrays(m):
    return {f.name: v for f in dataclasses.fields(m)
            if isinstance(v := getattr(m, f.name), np.ndarray)}


@pytest.mark.parametrize("name", ESTIMATORS)
def test_an_estimator_never_writes_into_its_measurements(log, husky_config, name):
    frames, read = log
    ms = copy.deepcopy(read)
    for m in ms:
        for v in _arrays(m).values():
            v.setflags(write=False)  # a write now raises instead of passing unseen
    config = husky_config if name != "batch_fixed_lag" else apply_overrides(
        husky_config, {"graph.lag": BATCH_FIXED_LAG_WINDOW})
    est = make_estimator(name, config, frames)
    for m in ms:
        est.process(m)
    assert len(est.finish()) or name == "fixed_lag"  # (fixed_lag may stream its states)


def test_the_next_estimator_sees_the_log_as_read(log, husky_config):
    frames, read = log
    ms = copy.deepcopy(read)
    est = make_estimator("isam2", husky_config, frames)
    for m in ms:
        est.process(m)
    est.finish()
    turning = [m for m in read if isinstance(m, Odometry) and abs(m.angular_velocity[2]) > 0.05]
    assert turning, f"the first {SECONDS:g} s should hold odometry of a turn"
    for a, b in zip(ms, read, strict=True):
        for key, v in _arrays(b).items():
            np.testing.assert_array_equal(getattr(a, key), v, err_msg=f"{a.sensor} {key}")
