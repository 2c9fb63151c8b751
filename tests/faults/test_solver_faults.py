"""Solver faults: the smoother's recovery path triggered on purpose, on every backend.

The fault hook (tests/conftest.py ``fault_hook``, installed on the smoother's solver by
``faulty_at_fixes``) puts a degenerate factor into the next update, which makes GTSAM raise
"Indeterminate linear system". Every backend rebuilds its solver from the smoother's window
and carries on (batch: its online iSAM2).
tests/graph/test_graph_recovery.py checks isam2 and fixed_lag on KITTI; here every backend
on the husky bag (batch_fixed_lag too), through the pipeline: the recoveries are counted
in the run summary, the run reaches the end of the log, the outputs are complete, and the
estimate is as good as the clean run's (within 2x).
"""

from __future__ import annotations

import numpy as np
import pytest
from fault_helpers import (
    FAULT_AT,
    WINDOW,
    check_files,
    check_finite,
    config_for,
    reference_error,
)

from graphloc.estimator import make_estimator
from graphloc.measurements import Gnss
from graphloc.pipeline import run_estimator

BACKENDS = ("isam2", "fixed_lag", "batch_fixed_lag", "batch")
FAULTY_FIXES = {15, 28}  # GNSS fix numbers (2.5 Hz: 6 s and 11 s in) that carry a fault


@pytest.fixture(scope="module")
def husky_window(husky_log):
    stream = husky_log.stream(husky_log.window(WINDOW))
    ms = list(stream)
    return stream, ms, [m for m in ms if isinstance(m, Gnss)]


@pytest.mark.parametrize("backend", BACKENDS)
def test_recovery_is_counted_and_the_run_goes_on(husky_log, husky_window, backend, tmp_path,
                                                  faulty_at_fixes):
    stream, ms, fixes = husky_window
    clean = run_estimator(ms, make_estimator(backend, stream.config, stream.frames))
    assert clean.summary["estimator_summary"]["recoveries"] == 0

    smoother = make_estimator(backend, stream.config, stream.frames)
    r = run_estimator(ms, faulty_at_fixes(smoother, FAULTY_FIXES), tmp_path,
                      stream_report=stream.report.to_dict)
    s = r.summary["estimator_summary"]
    # batch too: its online iSAM2 meets the faults and is rebuilt; its final Levenberg-
    # Marquardt run, whose damping makes the unconstrained variable harmless, needs nothing.
    assert s["recoveries"] == len(FAULTY_FIXES), s["recovery_log"]
    assert any("Indeterminate" in line for line in s["recovery_log"]), s["recovery_log"]
    assert not check_finite(r) and not check_files(r)
    assert r.online.t[-1] > ms[-1].t - 0.5  # it went on to the end of the log
    assert np.all(np.diff(r.final.t) > 0)
    since = husky_log.t0 + FAULT_AT
    err = reference_error(husky_log, r.final, fixes, since)
    base = reference_error(husky_log, clean.final, fixes, since)
    print(f"{backend}: {s['recoveries']} recoveries; error after the faults {err:.2f} m, "
          f"clean {base:.2f} m")
    assert err < 2 * base
    # Before the faults, the smoothed trajectory stays the failed solver's smoothed one
    # (a rebuild keeps it), far closer to the clean run's than the filtered states are.
    last_fault = fixes[max(FAULTY_FIXES) - 1].t
    t = clean.final.t[clean.final.t < last_fault]
    assert len(t) > 10
    def gap(tr):
        d = [np.interp(t, tr.t, tr.position[:, k]) - np.interp(t, clean.final.t,
             clean.final.position[:, k]) for k in range(2)]
        return float(np.sqrt(np.mean(np.square(d[0]) + np.square(d[1]))))
    print(f"  before the faults: {gap(r.final):.4f} m from the clean smoothed run, the "
          f"filtered states {gap(r.online):.4f} m")
    # (Before, a rebuilt isam2 gave the states it lost their filtered estimates: 0.36 m.)
    # 0.75, not 0.4: the rebuilt window's priors are marginals, and lose the strong
    # correlation of the oldest pose with the receiver's GNSS bias (with white GNSS errors
    # 0.4x held), and since odometry's random walk the filtered states lie closer to the
    # smoothed ones (batch_fixed_lag: 0.071 m against filtered 0.108, was 0.062 against
    # 0.116). The failure this guards gave the lost states their filtered estimates: 1.0x.
    # A joint prior on pose and bias would restore 0.4x.
    assert gap(r.final) < 0.75 * gap(r.online)


@pytest.fixture(scope="module")
def sim_5hz(tmp_path_factory):
    """20 s of the simulated drive with GNSS at 5 Hz and the IMU at 50 Hz: keyframes every
    0.2 s (one per fix)."""
    from fault_helpers import SIM_SCENARIO, Stream, fault_config, sim_truth

    from graphloc.config import load_config
    from graphloc.sim import simulate
    from graphloc.sim.scenarios import Scenario

    spec = {**SIM_SCENARIO, "duration": 20.0,
            "imus": [{**SIM_SCENARIO["imus"][0], "rate": 50.0}],
            "gnss": {**SIM_SCENARIO["gnss"], "rate": 5.0}}
    res = simulate(Scenario.model_validate(spec), tmp_path_factory.mktemp("sim5") / "s.mcap",
                   seed=8)
    from graphloc.sources import open_source

    config = fault_config(load_config(res.config))
    stream = Stream(open_source(res.log, config), config)
    return stream, list(stream), sim_truth(res)


@pytest.mark.parametrize("backend", ["isam2", "fixed_lag", "batch", "batch_fixed_lag"])
def test_no_recovery_needed_on_a_clean_drive(sim_5hz, backend):
    """A clean drive never needs the recovery path, and the smoother follows the truth."""
    stream, ms, truth = sim_5hz
    r = run_estimator(ms, make_estimator(backend, config_for(backend, stream.config),
                                         stream.frames))
    s = r.summary["estimator_summary"]
    err = np.sqrt(np.mean(np.sum((r.final.position[:, :2] - truth(r.final.t)[:, :2]) ** 2, 1)))
    print(f"{backend}: {s['recoveries']} recoveries, error to the truth {err:.2f} m")
    assert s["recoveries"] == 0, s["recovery_log"][:2]
    assert err < 1.5
