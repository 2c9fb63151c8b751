"""Input faults x every estimator, on the husky bag and on a simulated drive.

For each fault: no exception escapes, the estimates stay finite (covariances symmetric and
positive semi-definite), the run summary counts what the stream dropped or flagged per
sensor and reason, the output files are complete and readable, and after a GNSS jump the
error stays below twice the clean run's (or, where losing those fixes costs more, below 1.1x
the error of the run they are withheld from).
"""

from __future__ import annotations

import math

import pytest
from fault_helpers import (
    FAULT_AT,
    FAULT_NAMES,
    FAULTS,
    JUMP_WINDOW,
    LONG_WINDOW,
    MATRIX,
    WINDOW,
    Fault,
    ListSource,
    check_files,
    check_finite,
    in_window,
    reference_error,
    run_all,
    silent,
)

from graphloc.estimator import ESTIMATORS
from graphloc.measurements import Gnss, Imu
from graphloc.sources import Stream


def _counted(report: dict, sensor: str | None, what: str, prefix: str) -> int:
    rows = report.values() if sensor is None else [report.get(sensor, {})]
    return sum(n for row in rows for k, n in row.get(what, {}).items() if k.startswith(prefix))


# Cells of the matrix that fail because of a bug outside graphloc/sources, with the fix
# the report gives; strict: the day the fix lands, the xfail fails and must be removed.
KNOWN: dict[tuple[str, str, str], str] = {}


@pytest.fixture(scope="session")
def clean_runs(log, tmp_path_factory):
    """The clean window of each log through every estimator (the baseline); as long as the
    longest fault window, the cells cut it to theirs."""
    stream = log.stream(log.window(JUMP_WINDOW))
    ms = list(stream)
    fixes = [m for m in ms if isinstance(m, Gnss)]
    return run_all(stream, tmp_path_factory.mktemp(f"clean_{log.name}"), ms=ms), fixes


_FAULTY: dict[tuple[str, str], tuple] = {}


def faulty(log, fault: Fault):
    """(stream, measurements, report) of ``log`` with ``fault``, built once per pair."""
    key = (log.name, fault.name)
    if key not in _FAULTY:
        stream = log.stream(fault.apply(log.window(fault.window), log.t0))
        ms = list(stream)
        _FAULTY[key] = stream, ms, stream.report.to_dict()
    return _FAULTY[key]


@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_NAMES)
def test_fault_is_reported(log, fault: Fault):
    """The stream says what it dropped or repaired, per sensor and reason, and every
    message read is passed or dropped for a reason."""
    _, _, report = faulty(log, fault)
    failures = []
    for kind, what, prefix in fault.expect:
        sensor = None if kind == "*" else log.sensor(kind)
        if _counted(report, sensor, what, prefix) == 0:
            failures.append(f"stream report counts no {what} '{prefix}*' for {kind}: {report}")
    for name, row in report.items():
        if row["read"] != row["passed"] + sum(row["dropped"].values()):
            failures.append(f"{name}: read {row['read']} != passed + dropped ({row})")
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_NAMES)
def test_fault(log, fault: Fault, estimator: str, clean_runs, tmp_path, request):
    """One cell of the matrix: the estimator survives the fault, finite, with complete
    outputs and the stream's counts in its summary; after a GNSS jump its error stays
    below twice the clean run's."""
    reason = KNOWN.get((log.name, fault.name, estimator))
    if reason:
        request.applymarker(pytest.mark.xfail(strict=True, reason=reason))
    clean, clean_fixes = clean_runs
    stream, ms, report = faulty(log, fault)
    if fault.name == "clean":  # the baseline itself, cut to the window every fault has
        ms = [m for m in ms if m.t < log.t0 + WINDOW]
    o = run_all(stream, tmp_path, (estimator,), ms=ms)[estimator]
    row: dict = {"status": "survived"}
    MATRIX[(log.name, fault.name, estimator)] = row
    if o.error is not None:
        row["status"] = f"raised {type(o.error).__name__}: {o.error}"
        raise AssertionError(row["status"]) from o.error
    r = o.result
    problems = check_finite(r) + check_files(r)
    if len(r.final) == 0:
        problems.append("no estimate at all")
    if r.summary["stream"] != report:
        problems.append("summary['stream'] is not the stream's report")
    if fault.jump is not None and len(r.final):
        since = log.t0 + FAULT_AT
        err = reference_error(log, r.final, clean_fixes, since)
        base = reference_error(log, clean[estimator].result.final, clean_fixes, since)
        row.update(error_after=err, clean_error=base)
        if not err < 2 * base:
            # Losing the 3 s of fixes alone can cost that much to an estimator whose clean
            # run is close to them (the UKF on the husky: 0.25 m clean, 0.55 m without the
            # fixes). The jump must then leave no trace beyond that: compare with the same
            # run with the jumped fixes withheld.
            kept = [m for m in ms if not (isinstance(m, Gnss)
                                          and in_window(m, log.t0, FAULT_AT, FAULT_AT + 3))]
            w = run_all(stream, tmp_path / "withheld", (estimator,), ms=kept)[estimator]
            withheld = (math.inf if w.error is not None else
                        reference_error(log, w.result.final, clean_fixes, since))
            row.update(withheld_error=withheld)
            if not err < 1.1 * withheld:
                problems.append(f"error after the {fault.jump} m jump {err:.2f} m >= 2 x clean "
                                f"{base:.2f} m and >= 1.1 x {withheld:.2f} m with the jumped "
                                "fixes withheld")
    if problems:
        row["status"] = "; ".join(problems)
    assert not problems, "\n".join(problems)


def test_gnss_jump_rejected_by_the_ekf_gate(log, tmp_path):
    """A 10 m jump is rejected by the EKF's Mahalanobis gate, and counted as such."""
    fault = next(f for f in FAULTS if f.name == "gnss_jump_10m")
    stream = log.stream(fault.apply(log.window(WINDOW), log.t0))
    ms = list(stream)
    gps = log.sensor("gnss")
    jumped = sum(1 for m in ms if isinstance(m, Gnss)
                 and log.t0 + FAULT_AT <= m.t < log.t0 + FAULT_AT + 3)
    for name, o in run_all(stream, tmp_path, ("ekf", "ekf_rts"), ms=ms).items():
        assert o.error is None, o.error
        rejected = o.result.summary["estimator_summary"]["sensors"][gps]["rejected_by_gate"]
        assert rejected >= jumped, f"{name}: {rejected} of {jumped} jumped fixes rejected"


SILENCES = {"husky": Gnss, "sim": Imu}  # the sensor silenced for 120 s in each log


def test_one_sensor_silent_120s(log, tmp_path):
    kind = SILENCES[log.name]
    ms = silent((kind,), 5.0, 120.0)(log.window(LONG_WINDOW), log.t0)
    # Keyframes every second: 130 s of log at the suite's cost of 20 s.
    graph = log.config.graph.model_copy(update={"keyframe_period": 1.0})
    stream = Stream(ListSource(ms, log.static_transforms), log.config.model_copy(
        update={"graph": graph}))
    ms = list(stream)
    name = next(s.name for s in log.config.sensors
                if s.kind == ("gnss" if kind is Gnss else "imu"))
    failures = []
    for est, o in run_all(stream, tmp_path, ms=ms).items():
        if o.error is not None:
            failures.append(f"{est}: raised {o.error!r}")
            MATRIX[(log.name, f"{name}_silent_120s", est)] = {"status": f"raised {o.error!r}"}
            continue
        r = o.result
        problems = check_finite(r) + check_files(r)
        if not r.final.t[-1] > log.t0 + LONG_WINDOW - 5:
            problems.append("the run did not reach the end of the log")
        if est.startswith("ekf"):
            silence = r.summary["estimator_summary"]["sensors"][name]["longest_silence"]
            if not math.isclose(silence, 120.0, abs_tol=1.0):
                problems.append(f"summary: longest silence of {name} {silence:.1f} s, not 120")
        MATRIX[(log.name, f"{name}_silent_120s", est)] = {
            "status": "; ".join(problems) or "survived"}
        failures += [f"{est}: {p}" for p in problems]
    assert not failures, "\n".join(failures)
