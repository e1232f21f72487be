"""Multicopter kinematics: limits, arrival without overshoot, yaw rate, attitude tilt."""

from __future__ import annotations

import math

import numpy as np
import pytest

from search.errors import ConfigError
from search.vehicle import Vehicle, VehicleLimits

DT = 0.03276


def fly(v: Vehicle, seconds: float) -> dict[str, np.ndarray]:
    rows = []
    for _ in range(int(round(seconds / DT))):
        v.step(DT)
        rows.append((v.t_s, v.e, v.n, v.u, v.ve, v.vn, v.vu, v.yaw_deg, v.roll_deg, v.pitch_deg))
    a = np.array(rows)
    return dict(zip(("t", "e", "n", "u", "ve", "vn", "vu", "yaw", "roll", "pitch"), a.T))


def airborne(alt: float = 30.0) -> Vehicle:
    v = Vehicle()
    v.takeoff(alt)
    fly(v, 40)
    return v


def test_takeoff_climbs_vertically_within_the_climb_limit():
    v = Vehicle()
    v.takeoff(30.0)
    a = fly(v, 30)
    lim = VehicleLimits()
    assert a["u"][-1] == pytest.approx(30.0, abs=0.01)
    assert a["vu"].max() <= lim.max_climb_mps + 1e-9
    assert np.all(np.abs(np.diff(a["vu"])) <= lim.max_vaccel_mps2 * DT + 1e-9)
    assert np.abs(a["e"]).max() == 0 and np.abs(a["n"]).max() == 0
    # 30 m at <= 2.5 m/s takes at least 12 s
    assert a["t"][np.argmax(a["u"] >= 29.9)] >= 12.0


def test_goto_respects_speed_and_acceleration_and_stops_on_target():
    v = airborne()
    v.speed_mps = 8.0
    v.goto(-200.0, 50.0, 30.0)
    a = fly(v, 60)
    speed = np.hypot(a["ve"], a["vn"])
    assert speed.max() <= 8.0 + 1e-9
    accel = np.hypot(np.diff(a["ve"]), np.diff(a["vn"])) / DT
    assert accel.max() <= VehicleLimits().max_accel_mps2 + 1e-6
    assert v.distance_to_target_m() < 0.01
    # no overshoot: the distance to the target never grows along the way (to numerical noise)
    dist = np.hypot(a["e"] + 200.0, a["n"] - 50.0)
    assert np.all(np.diff(dist) <= 1e-9)
    assert v.path_m == pytest.approx(math.hypot(200, 50), rel=1e-3)


def test_yaw_turns_at_the_rate_limit_the_short_way():
    v = airborne()
    v.set_heading(270.0)              # from 0: the short way is -90 deg
    a = fly(v, 1.0)
    rate = VehicleLimits().max_yaw_rate_dps
    assert (a["yaw"][-1] - 360.0) == pytest.approx(-rate * len(a["t"]) * DT, abs=1e-6)
    fly(v, 3.0)
    assert v.yaw_deg == pytest.approx(270.0)


def test_goto_faces_the_direction_of_travel():
    v = airborne()
    v.goto(100.0, 0.0, 30.0)          # due east
    fly(v, 5)
    assert v.yaw_deg == pytest.approx(90.0, abs=1e-6)


def test_attitude_tilts_toward_acceleration_and_motion():
    v = airborne()
    assert abs(v.roll_deg) < 1e-6 and abs(v.pitch_deg) < 1e-6       # hover: level
    v.set_heading(0.0)
    fly(v, 3)
    v.set_velocity(0.0, 5.0, 0.0)     # accelerate north while facing north -> nose down
    a = fly(v, 1.0)
    assert a["pitch"].min() < -8.0 and np.abs(a["roll"]).max() < 1e-6
    b = fly(v, 20)                    # cruising at 5 m/s: a few degrees nose down from drag
    assert -6.0 < b["pitch"][-1] < -3.0
    v.set_velocity(5.0, 0.0, 0.0)     # turn east while facing north -> roll right
    c = fly(v, 1.0)
    assert c["roll"].max() > 5.0
    assert np.all(np.abs(np.concatenate([a["pitch"], b["pitch"], c["roll"]])) <= VehicleLimits().max_tilt_deg)


def test_velocity_mode_holds_the_commanded_velocity_and_climb_limits():
    v = airborne()
    v.set_velocity(3.0, -4.0, -5.0)   # descent is limited to 1.5 m/s
    a = fly(v, 10)
    assert (a["ve"][-1], a["vn"][-1]) == pytest.approx((3.0, -4.0))
    assert a["vu"][-1] == pytest.approx(-VehicleLimits().max_descent_mps)


def test_hold_brakes_to_a_stop_at_the_stopping_point():
    v = airborne()
    v.set_velocity(0.0, 6.0, 0.0)
    fly(v, 10)
    _, n_stop, _ = v.stopping_point()
    v.hold()
    fly(v, 10)
    assert math.hypot(v.ve, v.vn) < 1e-6
    assert v.n == pytest.approx(n_stop, abs=0.5)


def test_land_ends_on_the_ground():
    v = airborne(25.0)
    v.land()
    fly(v, 40)
    assert v.mode == "ground" and v.u == 0.0


def test_limits_are_validated():
    with pytest.raises(ConfigError, match="max_accel_mps2"):
        VehicleLimits(max_accel_mps2=0.0)
    with pytest.raises(ConfigError, match="default_speed_mps"):
        VehicleLimits(default_speed_mps=20.0)
