"""IMU samples that land late (a live node not waiting for the IMU): the keyframes made before
them get a provisional IMU factor, replaced by the complete one when the samples land
(graph.keyframes.Motion, GraphSmoother.complete_late). The reference is the same data fused
in stamp order: what the feature promises to give back.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from graphloc.config import ImuNoise
from graphloc.distributed.grid import apply_overrides
from graphloc.graph import GraphSmoother
from graphloc.graph.preintegration import ImuPreintegrator, imu_params, outage_params
from graphloc.measurements import Imu

NOISE = ImuNoise()


def _preintegrator() -> ImuPreintegrator:
    # A mount turned and 0.4 m off base_link: the lever-arm terms use successive samples.
    imu = ImuPreintegrator(imu_params(NOISE, 9.81, None), outage_params(
        NOISE, 9.81, None, 1.0, (0.05, 0.05, 0.2)), gtsam.Rot3.Rz(0.3).matrix(),
        np.array([0.4, 0.1, 0.0]), max_hold=0.1, period=0.01)
    imu.record = True
    imu.hold(0.0, np.array([0.2, 0.0, 9.8]), np.array([0.0, 0.0, 0.1]))
    imu.reset(gtsam.imuBias.ConstantBias(np.array([0.01, 0, 0]), np.array([0, 0, 1e-3])))
    return imu


def _samples(n: int) -> list[tuple[float, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(3)
    return [(0.01 * (k + 1), np.array([0.2, 0.0, 9.8]) + rng.normal(0, 0.3, 3),
             np.array([0.0, 0.0, 0.1 + 0.5 * k / n]) + rng.normal(0, 0.01, 3))
            for k in range(n)]


def _fed(samples, cuts: tuple[float, ...]) -> ImuPreintegrator:
    """Samples held in turn, each cut before it integrated to as it came."""
    imu = _preintegrator()
    for t, acc, gyro in samples:
        for c in cuts:
            if imu.t is not None and imu.t < c < t:
                imu.integrate_to(c)
        imu.hold(t, acc, gyro)
    return imu


def _same(a: ImuPreintegrator, b: ImuPreintegrator) -> None:
    pa, pb = a.current, b.current
    assert pa.deltaTij() == pytest.approx(pb.deltaTij(), abs=1e-12)
    np.testing.assert_allclose(pa.deltaPij(), pb.deltaPij(), atol=1e-12)
    np.testing.assert_allclose(pa.deltaVij(), pb.deltaVij(), atol=1e-12)
    np.testing.assert_allclose(pa.deltaRij().matrix(), pb.deltaRij().matrix(), atol=1e-12)
    np.testing.assert_allclose(pa.preintMeasCov(), pb.preintMeasCov(), atol=1e-15)


def test_a_replayed_interval_is_the_one_integrated_in_stamp_order():
    samples = _samples(12)
    cuts = (0.035, 0.072, 0.105)  # other sensors' stamps: each splits a held sample's step
    in_order = _fed(samples, cuts)
    in_order.integrate_to(0.125)
    # The last four land after the odometry at 0.105 s and a keyframe at 0.125 s: the
    # sample held at 0.08 s stood in for them, and the cut at 0.105 s fell inside it.
    early = _fed(samples[:8], cuts)
    early.integrate_to(0.105)
    early.integrate_to(0.125)
    assert abs(early.current.deltaVij()[0] - in_order.current.deltaVij()[0]) > 1e-4
    _same(early.replayed(samples[8:], 0.125), in_order)
    # The interval after it starts holding its last sample, not the one that stood in.
    after = _preintegrator().replayed([], 0.125).split()  # (any start: replaced below)
    after.integrate_to(0.16)
    nxt = _preintegrator().replayed(samples, 0.125).split()
    nxt.integrate_to(0.16)
    _same(after.replayed([], 0.16, in_order.held_sample()), nxt)


def _live(config, frames, messages, backend: str, delay: float, complete: bool,
          start: float):
    """The smoother fed as a live node feeds it: the IMU landing ``delay`` s after its stamps
    (from ``start`` on; in stamp order before, so that every run starts up alike). A sample
    stamped before a message already fused goes in if the smoother takes it, else it is
    dropped. (smoothed trajectory, samples dropped, samples taken late, summary)"""
    head = [m for m in messages if m.t < start]
    tail = sorted((m for m in messages if m.t >= start),
                  key=lambda m: m.t + (delay if isinstance(m, Imu) else 0.0))
    smoother = GraphSmoother(config, frames, backend)
    if complete:
        assert smoother.complete_late({"imu0"})
    fused, dropped, taken = -np.inf, 0, 0
    for m in head + tail:
        if m.t < fused:
            if not smoother.takes_late(m):
                dropped += 1
                continue
            taken += 1
        smoother.process(m)
        fused = max(fused, m.t)
    return smoother.finish(), dropped, taken, smoother.summary()


def _apart(a, b) -> float:
    """RMS horizontal distance of trajectory ``a`` from ``b`` at a's stamps."""
    xy = np.stack([np.interp(a.t, b.t, b.position[:, k]) for k in (0, 1)], 1)
    return float(np.sqrt(np.mean(np.sum((a.position[:, :2] - xy) ** 2, axis=1))))


@pytest.mark.parametrize("backend", ["isam2", "fixed_lag"])
def test_late_imu_samples_give_the_graph_of_stamp_order(husky_config, husky_stream,
                                                         backend: str) -> None:
    # husky_bag1's first minute. Keyframes at the fixes only, and the IMU's orientation not
    # fused, so that every run makes the same keyframes with the same factors but the IMU's.
    config = apply_overrides(husky_config, {
        "graph.keyframe_period": 1000.0,
        "sensors.imu0.fuse": ["vroll", "vpitch", "vyaw", "ax", "ay", "az"]})
    stream, measurements = husky_stream
    t0 = measurements[0].t
    messages = [m for m in measurements if m.t - t0 < 60.0]

    def run(delay: float, complete: bool):
        return _live(config, stream.frames, messages, backend, delay, complete, t0 + 20.0)

    ref, *_ = run(0.0, False)
    got, dropped, taken, summary = run(0.03, True)
    assert dropped == 0 and taken > 300  # every sample landed 30 ms late: none lost
    assert summary["recoveries"] == 0
    print(f"\n{backend}: {taken} samples late, smoothed {1e3 * _apart(got, ref):.3f} mm from "
          "stamp order", end="")
    assert _apart(got, ref) < 1e-3  # the graph stamp order would have built
    lost, dropped, taken, _ = run(0.03, False)  # the same samples dropped instead
    assert taken == 0 and dropped > 300
    print(f"; dropped instead: {1e3 * _apart(lost, ref):.1f} mm")
    assert _apart(lost, ref) > 5e-3


@pytest.mark.parametrize(("backend", "overrides", "delay", "silence"), [
    # Later than the IMU's hold (three periods): the keyframes see it fall silent, so a
    # provisional held factor comes back measured, with a nonholonomic factor beside it.
    ("isam2", {"graph.nonholonomic_sigma": 0.1}, 0.13, None),
    # Silent for longer than the window (25-33 s, lag 5 s): nothing opened in the silence
    # is left for the window to marginalize while the solver is asked to remove it.
    ("fixed_lag", {}, 0.03, (25.0, 33.0)),
])
def test_late_imu_samples_keep_one_imu_factor_per_interval(husky_config, husky_stream, backend,
                                                           overrides, delay, silence) -> None:
    stream, measurements = husky_stream
    t0 = measurements[0].t
    config = apply_overrides(husky_config, overrides) if overrides else husky_config
    messages = [m for m in measurements if m.t - t0 < 45.0 and not (
        silence and isinstance(m, Imu) and silence[0] <= m.t - t0 < silence[1])]
    smoothed, _, taken, summary = _live(config, stream.frames, messages, backend, delay, True,
                                        t0 + 20.0)
    assert taken > 100 and summary["recoveries"] == 0
    factors = summary["factors"]
    # Every interval between keyframes has its IMU factor once: replaced, never doubled.
    assert factors.get("imu", 0) + factors.get("imu_outage", 0) == summary["keyframes"] - 1
    assert len(smoothed) == summary["keyframes"]
