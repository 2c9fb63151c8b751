"""inspect_log: topics, types, counts, rates and gaps, without a configuration."""

from __future__ import annotations

import numpy as np
import pytest
from fakebag import imu, tf, write_bag
from rich.console import Console

from graphloc.sources.inspect import inspect_log, print_inspect

HUSKY_RATES = {"/imu/data": 30.0, "/husky_velocity_controller/odom": 10.0, "/fix": 2.5}
HUSKY_COUNTS = {"/imu/data": 11865, "/husky_velocity_controller/odom": 3952, "/fix": 989}


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3", "mcap"])
def test_husky_topics_rates(husky_bags, fmt):
    info = inspect_log(husky_bags[fmt])
    rates = {t: round(v["rate_hz"], 2) for t, v in info["topics"].items()}
    print(fmt, info["format"], rates)
    assert set(info["topics"]) == set(HUSKY_RATES)
    for topic, rate in HUSKY_RATES.items():
        t = info["topics"][topic]
        assert t["rate_hz"] == pytest.approx(rate, rel=0.01)
        assert t["count"] == HUSKY_COUNTS[topic]
        assert t["gaps"] == []
    assert info["topics"]["/imu/data"]["type"] == "sensor_msgs/msg/Imu"
    assert info["duration"] == pytest.approx(395.3, abs=0.1)


def test_stamps_read_from_bytes_match_deserialized(husky_stream):
    """inspect reads header stamps from raw bytes; they must be the messages' stamps."""
    info = inspect_log(husky_stream[0].source.path)
    first_imu = next(m.t for m in husky_stream[1] if m.sensor == "imu0")
    assert info["start"] + info["topics"]["/imu/data"]["first"] == pytest.approx(first_imu,
                                                                                 abs=1e-6)


def test_gap_and_tf_static(tmp_path):
    stamps = [10 + 0.1 * k for k in range(20)] + [14 + 0.1 * k for k in range(20)]
    msgs = [("/tf_static", tf(10.0, ("base_link", "imu_link", (0, 0, 0), (0, 0, 0, 1))), 10.0)]
    msgs += [("/imu", imu(t), t + 0.02) for t in stamps]
    info = inspect_log(write_bag(tmp_path / "gap.bag", msgs))
    assert info["topics"]["/tf_static"]["count"] == 1
    assert info["topics"]["/tf_static"]["type"] == "tf2_msgs/msg/TFMessage"
    gaps = info["topics"]["/imu"]["gaps"]
    assert len(gaps) == 1
    np.testing.assert_allclose(gaps[0], (1.9, 4.0), atol=1e-6)
    console = Console(record=True, width=160)
    print_inspect(info, console)
    text = console.export_text()
    assert "/tf_static" in text and "/imu" in text and "1.90-4.00" in text


def test_kitti():
    info = inspect_log("kitti")
    imu = info["topics"]["KittiEquivBiasedImu.txt"]
    gps = info["topics"]["KittiGps_converted.txt"]
    assert imu["rate_hz"] == pytest.approx(100, rel=0.01)
    assert gps["count"] == 470 and gps["rate_hz"] == pytest.approx(1.0, rel=0.01)
    # The ~1.9 s hole after the first IMU row.
    assert len(imu["gaps"]) == 1 and imu["gaps"][0][1] == pytest.approx(1.92, abs=0.01)
