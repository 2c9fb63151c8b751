"""One measurement stream, every estimator: each reads the measurements it is given and
leaves them as they were. ``Experiment.compare`` hands the same list to each estimator in
turn, so a write into one message's arrays would change what the next one sees.

husky_bag1 with config/husky.yaml: robot_localization's own file fuses only the wheel
odometry's linear velocity, so the twist's angular axes are the unfused fields an
estimator could be tempted to zero in place.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from graphloc.estimator import ESTIMATORS, make_estimator
from graphloc.measurements import Odometry
from graphloc.sources import open_stream

SECONDS = 15.0


def _first_seconds(bag, config):
    stream = open_stream(bag, config)
    ms = list(stream)
    return stream, list(itertools.takewhile(lambda m: m.t <= ms[0].t + SECONDS, ms))


def _arrays(m):
    return {f.name: v for f in dataclasses.fields(m)
            if isinstance(v := getattr(m, f.name), np.ndarray)}


@pytest.mark.parametrize("name", ESTIMATORS)
def test_an_estimator_never_writes_into_its_measurements(husky_bag, husky_config, name):
    stream, ms = _first_seconds(husky_bag, husky_config)
    for m in ms:
        for v in _arrays(m).values():
            v.setflags(write=False)  # a write now raises instead of passing unseen
    est = make_estimator(name, husky_config, stream.frames)
    for m in ms:
        est.process(m)
    assert len(est.finish()) or name == "fixed_lag"  # (fixed_lag may stream its states)


def test_the_next_estimator_sees_the_log_as_read(husky_bag, husky_config):
    stream, ms = _first_seconds(husky_bag, husky_config)
    est = make_estimator("isam2", husky_config, stream.frames)
    for m in ms:
        est.process(m)
    est.finish()
    _, fresh = _first_seconds(husky_bag, husky_config)
    turning = [(a, b) for a, b in zip(ms, fresh, strict=True)
               if isinstance(a, Odometry) and abs(b.angular_velocity[2]) > 0.05]
    assert turning, "the first 15 s should hold odometry of a turn"
    for a, b in zip(ms, fresh, strict=True):
        for key, v in _arrays(b).items():
            np.testing.assert_array_equal(getattr(a, key), v, err_msg=f"{a.sensor} {key}")
