"""graphloc.experiment: the one set-up under `graphloc run`, `compare`, each batch task and
the notebooks. A few seconds of the basic-motion scenario, with its ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graphloc.errors import GraphlocError
from graphloc.estimator import make_estimator
from graphloc.evaluation import compare, dropout_windows
from graphloc.experiment import Experiment
from graphloc.sim import simulate
from graphloc.sources import open_stream, reference_from_topic


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory):
    return simulate("01_basic_motion", tmp_path_factory.mktemp("drive") / "drive.mcap",
                    seed=3, duration=8.0)


def test_a_run_streamed_to_files_measures_as_the_same_run_in_memory(drive, tmp_path):
    exp = Experiment.from_files(drive.log, drive.config, reference="/ground_truth",
                                drops=["chassis:3-5"])
    spans: list[float | None] = []
    streamed = exp.run("ekf", tmp_path, bags=False, on_start=spans.append)
    held = exp.run("ekf")
    assert (tmp_path / "ekf.summary.json").is_file() and spans and spans[0] > 7
    a, b = streamed.measure(), held.measure()
    assert a is streamed.measure()  # measured once
    t0 = streamed.stream.start_time
    assert a.windows == b.windows == [(t0 + 3.0, t0 + 5.0)]
    ma, mb = a.evaluated[0].metrics, b.evaluated[0].metrics
    # The files hold what the TUM/CSV format keeps: the same figures to a micrometre.
    assert ma.matched == mb.matched and ma.ate["rmse"] == pytest.approx(mb.ate["rmse"], abs=1e-5)
    assert ma.horizontal  # two_d_mode: the x-y figures too


def test_compare_is_compare_on_the_stream_it_sets_up(drive):
    exp = Experiment.from_files(drive.log, drive.config)  # no reference: the ground truth
    outcome = exp.compare(["ekf", "ekf_rts"])
    result = outcome.comparison
    assert result.reference_spec == "/ground_truth" and "ground-truth topic" in result.reference_why
    # By hand, as the notebooks did before the experiment was one object.
    stream = open_stream(drive.log, exp.config)
    ms = list(stream)
    by_hand = compare(ms, {n: (lambda n=n: make_estimator(n, exp.config, stream.frames))
                           for n in ("ekf", "ekf_rts")},
                      reference_from_topic(drive.log, "/ground_truth"),
                      dropout_windows(stream.drops, stream.start_time), horizontal=True)
    assert [e.label for e in result.evaluated] == [e.label for e in by_hand.evaluated]
    for mine, theirs in zip(result.evaluated, by_hand.evaluated, strict=True):
        assert mine.metrics.ate == theirs.metrics.ate
        assert np.array_equal(mine.trajectory.position, theirs.trajectory.position)
    assert outcome.run is outcome.runs["ekf"] and outcome.measure() is result


def test_a_log_other_than_kitti_needs_its_configuration():
    with pytest.raises(GraphlocError, match="a configuration is needed") as err:
        Experiment.from_files(Path("drive.mcap"))
    assert err.value.key == "--config"


def test_unknown_estimators_are_named_before_the_log_is_read(drive):
    exp = Experiment.from_files(drive.log, drive.config)
    with pytest.raises(GraphlocError, match=r"unknown estimator\(s\) \['ekf2'\]"):
        exp.compare(["ekf", "ekf2"])
