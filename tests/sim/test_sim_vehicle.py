"""Ground truth of the scripted Ackermann vehicle, checked against geometry and hand sums."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError

from graphloc.sim.scenarios import load_scenario
from graphloc.sim.vehicle import Manoeuvre, Slip, VehicleSpec, drive

SCRIPT = TypeAdapter(list[Manoeuvre])


def script(*items: dict) -> list:
    return SCRIPT.validate_python(list(items))


@pytest.fixture(scope="module")
def turning_truth():
    """Scenario 02: a hard stop, reversing on lock, turns both ways."""
    sc = load_scenario("02_direction_change")
    return drive(sc.script, sc.vehicle, sc.rate), sc


def test_scenario_exercises_turns_and_reversing(turning_truth):
    truth, _ = turning_truth
    assert (truth.speed < -1.0).any() and (truth.speed > 5.0).any()
    assert (truth.steering > 0.2).any() and (truth.steering < -0.2).any()


def test_no_lateral_velocity_at_rear_axle(turning_truth):
    """Finite-difference positions in the body frame: over one step the rear axle moves on
    a circular arc, whose chord points along the mean of the start and end headings."""
    truth, _ = turning_truth
    dt = 1.0 / truth.rate
    d = np.diff(truth.position[:, :2], axis=0)
    mid = 0.5 * (truth.yaw[1:] + truth.yaw[:-1])
    lateral = -np.sin(mid) * d[:, 0] + np.cos(mid) * d[:, 1]
    forward = np.cos(mid) * d[:, 0] + np.sin(mid) * d[:, 1]
    assert np.max(np.abs(lateral / dt)) < 1e-9
    # The chord of an arc of length s and turn angle th is s * sin(th/2) / (th/2).
    s = (truth.speed[:-1] + 0.5 * truth.accel[:-1] * dt) * dt
    th = np.diff(truth.yaw)
    chord = s * np.sinc(th / (2 * np.pi))
    np.testing.assert_allclose(forward, chord, atol=1e-12)


def test_yaw_rate_is_bicycle_model(turning_truth):
    truth, sc = turning_truth
    L = sc.vehicle.wheelbase
    np.testing.assert_allclose(truth.yaw_rate, truth.speed * np.tan(truth.steering) / L,
                               rtol=1e-12, atol=1e-15)
    dt = 1.0 / truth.rate
    v_mean = truth.speed[:-1] + 0.5 * truth.accel[:-1] * dt
    np.testing.assert_allclose(np.diff(truth.yaw) / dt, v_mean * np.tan(truth.steering[:-1]) / L,
                               atol=1e-10)


def test_limits_are_respected(turning_truth):
    truth, sc = turning_truth
    v = sc.vehicle
    dt = 1.0 / truth.rate
    assert np.max(np.abs(truth.steering)) <= v.max_steering + 1e-12
    assert np.max(np.abs(np.diff(truth.steering))) <= v.max_steering_rate * dt + 1e-12
    # The script's hard stop brakes at 8 m/s^2, over the vehicle's 4; nothing is harder.
    assert np.max(np.abs(truth.accel)) == pytest.approx(8.0)
    np.testing.assert_allclose(np.diff(truth.speed), truth.accel[:-1] * dt, atol=1e-12)


def test_drive_distance_takes_the_hand_computed_time():
    """From rest at 2 m/s^2 to 5 m/s then cruising: 50 m take 5/2 + (50 - 6.25)/5 = 11.25 s."""
    truth = drive(script({"kind": "drive", "speed": 5, "distance": 50}, {"kind": "stop"}),
                  VehicleSpec(max_accel=2.0, max_decel=4.0), 100.0)
    braking = np.flatnonzero(truth.accel < 0)[0]
    assert truth.t[braking] == pytest.approx(11.25, abs=0.011)
    assert truth.position[braking, 0] == pytest.approx(50.0, abs=0.05)
    # Braking from 5 m/s at 4 m/s^2 takes 1.25 s and 3.125 m.
    assert truth.duration == pytest.approx(11.25 + 1.25, abs=0.02)
    assert truth.position[-1, 0] == pytest.approx(53.125, abs=0.06)
    assert truth.speed[-1] == 0.0


def test_turn_by_angle_and_radius():
    """A steady left turn on a 20 m circle: yaw rate v / R and the heading change asked."""
    sc = VehicleSpec(max_steering_rate_deg=1000.0)  # steer at once: a clean circle
    truth = drive(script({"kind": "turn", "speed": 5, "radius": 20, "angle_deg": 90}),
                  sc, 100.0)
    steady = truth.speed == pytest.approx(5.0)
    np.testing.assert_allclose(truth.yaw_rate[steady], 5.0 / 20.0, rtol=1e-12)
    assert math.degrees(truth.yaw[-1]) >= 90.0
    # The vehicle keeps the wheel while braking; 90 deg were reached at the goal.
    goal = np.flatnonzero(truth.yaw >= math.pi / 2 - 1e-9)[0]
    assert math.degrees(truth.yaw[goal]) == pytest.approx(90.0, abs=5.0 / 20.0 * 0.01 * 57.3)
    # On the circle the distance from its centre (0, 20) stays the radius.
    r = np.hypot(truth.position[steady, 0], truth.position[steady, 1] - 20.0)
    np.testing.assert_allclose(r[r.size // 2:], 20.0, atol=0.02)


def test_reverse_moves_backwards():
    truth = drive(script({"kind": "reverse", "speed": 2, "distance": 10}), VehicleSpec(), 50.0)
    assert truth.position[-1, 0] == pytest.approx(-10.0 - 0.5, abs=0.6)  # + braking
    assert np.all(truth.speed <= 0.0)


def test_duration_cuts_or_repeats_the_script():
    s = script({"kind": "drive", "speed": 4, "duration": 5}, {"kind": "stop", "hold": 1})
    once = drive(s, VehicleSpec(), 100.0)
    cut = drive(s, VehicleSpec(), 100.0, duration=3.0)
    assert cut.duration == pytest.approx(3.0) and len(cut) == 301
    np.testing.assert_array_equal(cut.position, once.position[:301])
    long = drive(s, VehicleSpec(), 100.0, duration=3 * once.duration)
    assert long.duration == pytest.approx(3 * once.duration)
    starts = np.flatnonzero((long.speed[:-1] == 0) & (long.speed[1:] > 0))
    assert len(starts) == 3  # the script ran three times, driving on from where it stopped
    assert long.position[-1, 0] > 2.5 * once.position[-1, 0]


def test_wheel_slip():
    s = script({"kind": "turn", "speed": 8, "radius": 15, "duration": 10})
    truth = drive(s, VehicleSpec(slip=Slip(speed_scale=0.95, lateral_gain=0.01)), 100.0)
    np.testing.assert_allclose(truth.speed, 0.95 * truth.wheel_speed)
    moving = truth.speed > 1.0
    # Side slip proportional to the lateral acceleration v * yaw rate.
    np.testing.assert_allclose(truth.lateral_velocity[moving],
                               0.01 * truth.speed[moving] * truth.yaw_rate[moving])
    assert np.max(truth.lateral_velocity) > 0.03


@pytest.mark.parametrize(
    "item, message",
    [
        ({"kind": "drive", "speed": 5}, "exactly one of"),
        ({"kind": "turn", "speed": 5, "angle_deg": 90}, "radius"),
        ({"kind": "drive", "speed": 0, "distance": 5}, "never reached"),
        ({"kind": "reverse", "speed": -2, "distance": 5}, "magnitude"),
        ({"kind": "drive", "speed": 5, "distance": 5, "sped": 3}, "Extra inputs"),
    ],
)
def test_bad_manoeuvres_are_refused(item, message):
    with pytest.raises(ValidationError, match=message):
        script(item)
