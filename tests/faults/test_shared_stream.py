"""One measurement stream, every estimator: each reads the measurements it is given and
leaves them as they were. ``Experiment.compare`` hands the same list to each estimator in
turn, so a write into one message's arrays would change what the next one sees.

husky_bag1 with config/husky.yaml: robot_localization's own file fuses only the wheel
odometry's linear velocity, so the twist's angular axes are the unfused fields an
estimator could be tempted to zero in place.
"""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest
from fault_helpers import array_fields, config_for, freeze

from graphloc.estimator import ESTIMATORS, make_estimator
from graphloc.measurements import Odometry
from graphloc.sources import open_stream

# Of the log: the smoothers start from the GNSS track after ~7 s, and it turns in them.
SECONDS = 15.0


@pytest.fixture(scope="module")
def log(husky_bag, husky_config):
    """(frames, the first SECONDS of the log as read); tests take copies."""
    stream = open_stream(husky_bag, husky_config)
    ms = list(stream)
    return stream.frames, list(itertools.takewhile(lambda m: m.t <= ms[0].t + SECONDS, ms))


@pytest.mark.parametrize("name", ESTIMATORS)
def test_an_estimator_never_writes_into_its_measurements(log, husky_config, name):
    frames, read = log
    ms = copy.deepcopy(read)
    freeze(ms)
    # (batch_fixed_lag in the fault suite's window: over the default one it took 18 s here)
    est = make_estimator(name, config_for(name, husky_config), frames)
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
        for key, v in array_fields(b).items():
            np.testing.assert_array_equal(getattr(a, key), v, err_msg=f"{a.sensor} {key}")
