"""Geometry of the field: geodetic <-> local ENU, vehicle attitude, ray angles in antenna frames.

Conventions
-----------
* ENU: east, north, up in metres from the field's home point (``EnuFrame``).
* Vehicle body frame: x forward, y right, z down (aerospace). Attitude is roll, pitch, yaw in
  degrees, applied yaw (about down, 0 = north, clockwise) then pitch then roll, as the flight logs
  and ArduPilot report them.
* An antenna frame is the body frame possibly flipped: its polar axis (theta = 0) is the body's
  ``+z`` (down) or ``-z`` (up). Ray angles are given as the polar angle from that axis and an
  azimuth about it, the form the measured pattern tables use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import pymap3d

from .errors import ConfigError, InputError

__all__ = [
    "EnuFrame",
    "Pose",
    "PoseTrack",
    "interpolate_pose",
    "body_to_enu_matrix",
    "ray_angles_in_body",
    "elevation_deg",
    "distance_3d_m",
]


@dataclass(frozen=True)
class EnuFrame:
    """A local east-north-up frame anchored at a geodetic point (WGS84, via pymap3d).

    Parameters
    ----------
    lat0_deg, lon0_deg : float
        Origin latitude and longitude in degrees.
    h0_m : float
        Origin height in metres (ellipsoidal or any consistent datum: only differences matter).
    """

    lat0_deg: float
    lon0_deg: float
    h0_m: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat0_deg) and -90.0 <= self.lat0_deg <= 90.0):
            raise ConfigError(f"EnuFrame.lat0_deg={self.lat0_deg!r}: must be in [-90, 90]")
        if not (math.isfinite(self.lon0_deg) and -180.0 <= self.lon0_deg <= 360.0):
            raise ConfigError(f"EnuFrame.lon0_deg={self.lon0_deg!r}: must be in [-180, 360]")
        if not math.isfinite(self.h0_m):
            raise ConfigError(f"EnuFrame.h0_m={self.h0_m!r}: must be finite")

    def to_enu(self, lat_deg, lon_deg, h_m):
        """Geodetic (degrees, metres) to ENU metres; scalars or arrays, returns ``(e, n, u)``."""
        return pymap3d.geodetic2enu(lat_deg, lon_deg, h_m, self.lat0_deg, self.lon0_deg, self.h0_m)

    def to_geodetic(self, e_m, n_m, u_m):
        """ENU metres to geodetic ``(lat_deg, lon_deg, h_m)``; scalars or arrays."""
        return pymap3d.enu2geodetic(e_m, n_m, u_m, self.lat0_deg, self.lon0_deg, self.h0_m)


@dataclass(frozen=True)
class Pose:
    """A vehicle state in the local ENU frame of the field.

    ``up_m`` is the height above the home point; yaw 0 is north, clockwise positive.
    """

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    ve_mps: float = 0.0
    vn_mps: float = 0.0
    vu_mps: float = 0.0

    @property
    def position_m(self) -> np.ndarray:
        """``[east, north, up]`` as a float64 array."""
        return np.array([self.east_m, self.north_m, self.up_m], dtype=np.float64)

    @property
    def velocity_mps(self) -> np.ndarray:
        """``[ve, vn, vu]`` as a float64 array."""
        return np.array([self.ve_mps, self.vn_mps, self.vu_mps], dtype=np.float64)

    def at(self, t_s: float) -> "Pose":
        """This pose dead-reckoned to time ``t_s`` with its velocity."""
        dt = t_s - self.t_s
        return replace(self, t_s=t_s, east_m=self.east_m + self.ve_mps * dt,
                       north_m=self.north_m + self.vn_mps * dt, up_m=self.up_m + self.vu_mps * dt)


def _wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def interpolate_pose(a: Pose, b: Pose, t_s: float) -> Pose:
    """Linear interpolation between two timestamped poses (angles along the short way round).

    Times outside ``[a.t_s, b.t_s]`` are extrapolated linearly; equal times return ``a`` moved to ``t_s``.
    """
    span = b.t_s - a.t_s
    if span == 0.0:
        return replace(a, t_s=t_s)
    w = (t_s - a.t_s) / span

    def lin(x, y):
        return x + (y - x) * w

    def ang(x, y):
        return float(_wrap_deg(x + _wrap_deg(y - x) * w))

    return Pose(t_s=t_s, east_m=lin(a.east_m, b.east_m), north_m=lin(a.north_m, b.north_m),
                up_m=lin(a.up_m, b.up_m), roll_deg=ang(a.roll_deg, b.roll_deg),
                pitch_deg=ang(a.pitch_deg, b.pitch_deg), yaw_deg=ang(a.yaw_deg, b.yaw_deg),
                ve_mps=lin(a.ve_mps, b.ve_mps), vn_mps=lin(a.vn_mps, b.vn_mps), vu_mps=lin(a.vu_mps, b.vu_mps))


def _check_finite(name: str, arr: np.ndarray) -> None:
    """Raise :class:`InputError` naming ``name`` and the first index where ``arr`` is not finite."""
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise InputError(f"PoseTrack: {name}[{bad[0]}] = {float(arr.flat[bad[0]])!r} is not finite")


class PoseTrack:
    """Timestamped poses as arrays, interpolated at any time (vectorised).

    Parameters
    ----------
    t_s, east_m, north_m, up_m : array_like
        Strictly increasing times and positions.
    roll_deg, pitch_deg, yaw_deg, ve_mps, vn_mps, vu_mps : array_like, optional
        Attitude and velocity; velocity defaults to the finite difference of positions.
        Every column given has the shape of ``t_s`` and finite values.

    Raises
    ------
    InputError
        A column of the wrong shape or with a non-finite value (named, with its index), or
        times that do not increase.
    """

    FIELDS = ("east_m", "north_m", "up_m", "roll_deg", "pitch_deg", "yaw_deg", "ve_mps", "vn_mps", "vu_mps")

    def __init__(self, t_s, east_m, north_m, up_m, roll_deg=None, pitch_deg=None, yaw_deg=None,
                 ve_mps=None, vn_mps=None, vu_mps=None) -> None:
        t = np.asarray(t_s, dtype=np.float64)
        if t.ndim != 1 or t.size == 0:
            raise InputError("PoseTrack: t_s must be a non-empty 1-D array")
        _check_finite("t_s", t)
        if t.size > 1 and not np.all(np.diff(t) > 0):
            bad = int(np.argmax(~(np.diff(t) > 0)))
            raise InputError(f"PoseTrack: t_s must be strictly increasing (index {bad + 1})")
        self.t_s = t
        zeros = np.zeros_like(t)
        cols = {"east_m": east_m, "north_m": north_m, "up_m": up_m, "roll_deg": roll_deg,
                "pitch_deg": pitch_deg, "yaw_deg": yaw_deg}
        for name, value in cols.items():
            arr = zeros if value is None else np.asarray(value, dtype=np.float64)
            if arr.shape != t.shape:
                raise InputError(f"PoseTrack: {name} has shape {arr.shape}, expected {t.shape}")
            _check_finite(name, arr)
            setattr(self, name, arr)
        for name, value, pos in (("ve_mps", ve_mps, self.east_m), ("vn_mps", vn_mps, self.north_m),
                                 ("vu_mps", vu_mps, self.up_m)):
            if value is None:
                arr = np.gradient(pos, t) if t.size > 1 else zeros
            else:
                # checked like the positions: a wrong length would only fail later, inside numpy
                arr = np.asarray(value, dtype=np.float64)
                if arr.shape != t.shape:
                    raise InputError(f"PoseTrack: {name} has shape {arr.shape}, expected {t.shape}")
                _check_finite(name, arr)
            setattr(self, name, arr)
        # unwrap yaw so linear interpolation goes the short way round
        self._yaw_unwrapped = np.degrees(np.unwrap(np.radians(self.yaw_deg)))

    def __len__(self) -> int:
        return self.t_s.size

    @classmethod
    def from_poses(cls, poses: Sequence[Pose]) -> "PoseTrack":
        """Build a track from a sequence of :class:`Pose` (sorted by time)."""
        cols = {f: [getattr(p, f) for p in poses] for f in cls.FIELDS}
        return cls([p.t_s for p in poses], **cols)

    def arrays_at(self, t_s) -> dict[str, np.ndarray]:
        """All pose fields interpolated at times ``t_s`` (clamped at the ends)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        out = {"t_s": t}
        for name in self.FIELDS:
            src = self._yaw_unwrapped if name == "yaw_deg" else getattr(self, name)
            val = np.interp(t, self.t_s, src)
            out[name] = _wrap_deg(val) if name == "yaw_deg" else val
        return out

    def pose_at(self, t_s: float) -> Pose:
        """The interpolated :class:`Pose` at one time."""
        a = self.arrays_at([t_s])
        return Pose(**{k: float(v[0]) for k, v in a.items()})

    def pose(self, i: int) -> Pose:
        """The i-th sample as a :class:`Pose`."""
        return Pose(t_s=float(self.t_s[i]), **{f: float(getattr(self, f)[i]) for f in self.FIELDS})


def body_to_enu_matrix(roll_deg, pitch_deg, yaw_deg) -> np.ndarray:
    """Rotation matrices taking body (forward, right, down) vectors to ENU; shape ``(..., 3, 3)``."""
    r, p, y = (np.radians(np.asarray(a, dtype=np.float64)) for a in (roll_deg, pitch_deg, yaw_deg))
    r, p, y = np.broadcast_arrays(r, p, y)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    # body -> NED: Rz(yaw) @ Ry(pitch) @ Rx(roll)
    ned = np.empty(r.shape + (3, 3))
    ned[..., 0, 0] = cy * cp
    ned[..., 0, 1] = cy * sp * sr - sy * cr
    ned[..., 0, 2] = cy * sp * cr + sy * sr
    ned[..., 1, 0] = sy * cp
    ned[..., 1, 1] = sy * sp * sr + cy * cr
    ned[..., 1, 2] = sy * sp * cr - cy * sr
    ned[..., 2, 0] = -sp
    ned[..., 2, 1] = cp * sr
    ned[..., 2, 2] = cp * cr
    # NED -> ENU: e = n_ned[1], n = n_ned[0], u = -n_ned[2]
    enu = np.empty_like(ned)
    enu[..., 0, :] = ned[..., 1, :]
    enu[..., 1, :] = ned[..., 0, :]
    enu[..., 2, :] = -ned[..., 2, :]
    return enu


def ray_angles_in_body(ray_enu, roll_deg, pitch_deg, yaw_deg, axis: str = "down", *, rot=None):
    """Polar angle and azimuth (degrees) of ENU ray directions in a vehicle-mounted antenna's frame.

    Parameters
    ----------
    ray_enu : array_like, shape (..., 3)
        Direction of the ray leaving the antenna (any length).
    roll_deg, pitch_deg, yaw_deg : array_like
        Vehicle attitude.
    axis : {"down", "up"}
        Which body direction the antenna's polar axis (theta = 0) points to.
    rot : numpy.ndarray, optional
        ``body_to_enu_matrix(roll_deg, pitch_deg, yaw_deg)``, when the caller already has it
        (the attitude arguments are then not read again).

    Returns
    -------
    theta_deg, phi_deg : numpy.ndarray
        Polar angle from the antenna axis in [0, 180] and azimuth in [0, 360) measured from
        body forward towards body right.
    """
    if axis not in ("down", "up"):
        raise ConfigError(f"antenna axis={axis!r}: must be 'down' or 'up'")
    v = np.asarray(ray_enu, dtype=np.float64)
    if rot is None:
        rot = body_to_enu_matrix(roll_deg, pitch_deg, yaw_deg)
    # body = R^T @ enu
    body = np.einsum("...ji,...j->...i", rot, v)
    norm = np.linalg.norm(body, axis=-1)
    norm = np.where(norm == 0.0, 1.0, norm)
    z = body[..., 2] if axis == "down" else -body[..., 2]
    theta = np.degrees(np.arccos(np.clip(z / norm, -1.0, 1.0)))
    phi = np.degrees(np.arctan2(body[..., 1], body[..., 0])) % 360.0
    return theta, phi


def elevation_deg(tx_enu, rx_enu) -> np.ndarray:
    """Elevation of ``rx`` seen from ``tx`` above the local horizontal (degrees, -90..90)."""
    d = np.asarray(rx_enu, dtype=np.float64) - np.asarray(tx_enu, dtype=np.float64)
    horiz = np.hypot(d[..., 0], d[..., 1])
    return np.degrees(np.arctan2(d[..., 2], horiz))


def distance_3d_m(tx_enu, rx_enu) -> np.ndarray:
    """Straight-line distance between two ENU points (metres)."""
    d = np.asarray(rx_enu, dtype=np.float64) - np.asarray(tx_enu, dtype=np.float64)
    return np.linalg.norm(d, axis=-1)
