"""The smoother's GNSS gate: fixes jumping 100 m away (multipath) are rejected by the sensor's
pose_rejection_threshold, as the EKF's Mahalanobis gate does, and the trajectory after the
jump stays as close to the truth as the clean run's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graphloc.config import load_config
from graphloc.estimator import make_estimator
from graphloc.evaluation import evaluate, reference_from_topic
from graphloc.measurements import Gnss
from graphloc.sim import simulate
from graphloc.sources import open_stream

GATE = 4.6  # sqrt of chi-square(3 dof) at 0.9999


@pytest.mark.parametrize("backend", ["isam2", "batch"])
def test_gnss_jump_rejected_by_the_gate(tmp_path, backend):
    """Every backend gates: batch keeps no running covariance, and asks its online solver
    for the newest keyframe's marginal when a fix is to be gated."""
    sim = simulate("04_gnss_odometry_long", tmp_path / "run", seed=2, duration=60.0)
    config = load_config(sim.config)
    gated = [s.model_copy(update={"pose_rejection_threshold": GATE}) if s.kind == "gnss"
             else s for s in config.sensors]
    config = config.model_copy(update={"sensors": tuple(gated)})
    stream = open_stream(sim.log, config)
    clean = list(stream)
    t0 = clean[0].t
    jumped = [dataclasses.replace(m, position=m.position + np.array([100.0, 0.0, 0.0]))
              if isinstance(m, Gnss) and 30.0 <= m.t - t0 < 33.0 else m for m in clean]
    n_jumped = sum(1 for a, b in zip(clean, jumped, strict=True) if a is not b)
    truth = reference_from_topic(sim.log, "/ground_truth")
    after = truth.slice(truth.t >= t0 + 30.0)
    errors, summaries = {}, {}
    for label, ms in (("clean", clean), ("jumped", jumped)):
        est = make_estimator(backend, config, stream.frames)
        for m in ms:
            est.process(m)
        errors[label] = evaluate(est.finish(), after).ate["rmse"]
        summaries[label] = est.summary()
    print(f"\n{backend} after a 100 m jump of {n_jumped} fixes: {errors['jumped']:.3f} m, "
          f"clean run {errors['clean']:.3f} m")
    gnss = next(s.name for s in config.sensors if s.kind == "gnss")
    assert summaries["jumped"]["sensors"][gnss]["rejected_by_gate"] >= n_jumped
    assert summaries["clean"]["sensors"][gnss]["rejected_by_gate"] <= 2  # inliers pass
    assert errors["jumped"] < 2 * errors["clean"]
