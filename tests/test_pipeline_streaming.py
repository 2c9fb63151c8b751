"""run_estimator(keep_states=False): nothing gathered in memory, the same files and answers."""

from __future__ import annotations

import numpy as np
import pytest

from graphloc.config import load_config
from graphloc.estimator import make_estimator
from graphloc.pipeline import run_estimator
from graphloc.sim import simulate
from graphloc.sources import open_stream
from graphloc.trajectory import TrajectoryFile, read_csv


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    log = tmp_path_factory.mktemp("drive") / "drive.mcap"
    simulate("one_hour", log, seed=7, duration=40.0, overwrite=True)
    return log


@pytest.mark.parametrize("name", ["fixed_lag", "ekf_rts"])
def test_streaming_run_writes_what_a_kept_run_writes(drive, tmp_path, name):
    config = load_config(drive.with_suffix(".yaml"))
    results = {}
    for keep in (True, False):
        stream = open_stream(drive, config)
        est = make_estimator(name, config, stream.frames, keep_history=keep)
        results[keep] = run_estimator(stream, est, tmp_path / str(keep), keep_states=keep)
    kept, streamed = results[True], results[False]
    # Streamed: the trajectories are the files, read back only when asked for.
    assert isinstance(streamed.online, TrajectoryFile)
    assert isinstance(streamed.smoothed, TrajectoryFile) == (name == "fixed_lag")
    assert streamed.summary["smoothed_states"] == kept.summary["smoothed_states"] > 300
    assert streamed.summary["final_position"] == kept.summary["final_position"]
    for part in ("online", "smoothed"):
        a = read_csv(kept.files[f"{part}_csv"])
        b = read_csv(streamed.files[f"{part}_csv"])
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.position, b.position)
    # (the CSV holds 10 significant digits)
    np.testing.assert_allclose(streamed.smoothed.position, kept.smoothed.position, atol=1e-6)
    assert kept.summary["final_position"] == pytest.approx(list(kept.smoothed.position[-1]))
