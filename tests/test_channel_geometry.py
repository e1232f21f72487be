"""channel.geometry: ENU frames, attitude rotations, ray angles, pose interpolation."""

from __future__ import annotations

import numpy as np
import pytest

from channel import ConfigError, EnuFrame, InputError, Pose, PoseTrack, interpolate_pose
from channel.geometry import body_to_enu_matrix, elevation_deg, ray_angles_in_body


def test_enu_roundtrip_and_scale():
    f = EnuFrame(35.7273679, -78.6962142, 0.0)
    e, n, u = f.to_enu(35.7273679 + 0.001, -78.6962142, 10.0)
    assert abs(e) < 1e-6 and n == pytest.approx(110.9, abs=0.3) and u == pytest.approx(10.0, abs=0.01)
    lat, lon, h = f.to_geodetic(123.0, -45.0, 30.0)
    back = f.to_enu(lat, lon, h)
    np.testing.assert_allclose(back, (123.0, -45.0, 30.0), atol=1e-6)
    with pytest.raises(ConfigError, match="lat0_deg"):
        EnuFrame(95.0, 0.0)


def test_body_rotation_conventions():
    # yaw 90 (east): body forward points east; body down points down
    r = body_to_enu_matrix(0.0, 0.0, 90.0)
    np.testing.assert_allclose(r @ [1, 0, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    # nose down (negative pitch, heading north) tilts the body's down axis backwards (south)
    r = body_to_enu_matrix(0.0, -10.0, 0.0)
    down = r @ [0, 0, 1]
    assert down[1] == pytest.approx(-np.sin(np.radians(10))) and down[2] < -0.98
    for angles in [(3.0, -7.0, 123.0), (-20.0, 15.0, -45.0)]:
        m = body_to_enu_matrix(*angles)
        np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(m) == pytest.approx(1.0)


def test_ray_angles_overhead_null_and_tilt():
    down_ray = np.array([0.0, 0.0, -1.0])
    theta, _ = ray_angles_in_body(down_ray, 0.0, 0.0, 0.0, axis="down")
    assert theta == pytest.approx(0.0, abs=1e-9)
    theta, _ = ray_angles_in_body(down_ray, 0.0, 0.0, 0.0, axis="up")
    assert theta == pytest.approx(180.0, abs=1e-9)
    # flying north pitched 8 deg nose-down: a rover straight below is 8 deg off the axis, ahead
    theta, phi = ray_angles_in_body(down_ray, 0.0, -8.0, 0.0, axis="down")
    assert theta == pytest.approx(8.0, abs=1e-9) and phi == pytest.approx(0.0, abs=1e-6)
    # horizontal ray is broadside whatever the yaw
    theta, _ = ray_angles_in_body([1.0, 1.0, 0.0], 0.0, 0.0, 37.0)
    assert theta == pytest.approx(90.0)
    with pytest.raises(ConfigError):
        ray_angles_in_body(down_ray, 0, 0, 0, axis="sideways")


def test_elevation():
    assert elevation_deg([0, 0, 1.5], [100, 0, 101.5]) == pytest.approx(45.0)


def test_interpolate_pose_wraps_yaw():
    a = Pose(0.0, 0.0, 0.0, 10.0, yaw_deg=350.0, ve_mps=1.0)
    b = Pose(2.0, 2.0, 4.0, 20.0, yaw_deg=10.0, ve_mps=3.0)
    m = interpolate_pose(a, b, 1.0)
    assert (m.east_m, m.north_m, m.up_m, m.ve_mps) == (1.0, 2.0, 15.0, 2.0)
    assert m.yaw_deg == pytest.approx(0.0, abs=1e-9)
    assert interpolate_pose(a, a, 5.0).t_s == 5.0
    assert a.at(2.0).east_m == 2.0


def test_pose_track():
    t = np.array([0.0, 1.0, 2.0])
    tr = PoseTrack(t, [0.0, 10.0, 20.0], [0, 0, 0], [5, 5, 5], yaw_deg=[170.0, -170.0, -150.0])
    np.testing.assert_allclose(tr.ve_mps, 10.0)
    p = tr.pose_at(0.5)
    assert p.east_m == 5.0 and abs(abs(p.yaw_deg) - 180.0) < 1e-9
    assert tr.pose(2).east_m == 20.0 and len(tr) == 3
    with pytest.raises(InputError, match="increasing"):
        PoseTrack([0.0, 0.0], [0, 1], [0, 0], [0, 0])
