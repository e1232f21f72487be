"""aerpawlib-shaped geometry types: :class:`Coordinate` (WGS84 + altitude) and :class:`VectorNED`.

Strategies written for AERPAW's ``aerpawlib`` use ``Coordinate(lat, lon, alt)`` and
``VectorNED(north, east, down)``; these classes keep those names and operators so such code reads
the same here:

* ``Coordinate + VectorNED -> Coordinate`` (and ``-``): move by a displacement in metres;
* ``Coordinate - Coordinate -> VectorNED``: the displacement from the right to the left operand;
* ``a.ground_distance(b)`` (horizontal metres), ``a.distance(b)`` (3-D metres), ``a.bearing(b)``
  (degrees clockwise from north, in [0, 360)).

Altitudes are metres above the home (take-off) point, as aerpawlib's relative frame. The maths is
on the WGS84 ellipsoid (ENU at the first operand), not a flat-earth shortcut: geodetic -> ENU by
pymap3d, ENU -> geodetic by :func:`enu_to_geodetic` (closed form, Bowring's formula, sub-millimetre
near the ground and ~50x faster than pymap3d's iteration, which matters at 30 conversions a second).
Note that :meth:`Coordinate.bearing` is the true bearing; aerpawlib's uses unscaled degree
differences and reads up to several degrees off at this latitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d

__all__ = ["Coordinate", "VectorNED", "enu_to_geodetic"]

_A = 6378137.0                      # WGS84 semi-major axis (m)
_F = 1.0 / 298.257223563
_B = _A * (1.0 - _F)
_E2 = _F * (2.0 - _F)               # first eccentricity squared
_EP2 = (_A * _A - _B * _B) / (_B * _B)


def enu_to_geodetic(east_m: float, north_m: float, up_m: float, lat0_deg: float, lon0_deg: float,
                    h0_m: float = 0.0) -> tuple[float, float, float]:
    """Local ENU metres around (lat0, lon0, h0) to WGS84 (lat_deg, lon_deg, h_m), scalars.

    Closed form: ENU -> ECEF exactly, then ECEF -> geodetic with Bowring's formula (one step;
    errors far below a millimetre for heights within kilometres of the ellipsoid).
    """
    phi0, lam0 = math.radians(lat0_deg), math.radians(lon0_deg)
    sp, cp, sl, cl = math.sin(phi0), math.cos(phi0), math.sin(lam0), math.cos(lam0)
    n0 = _A / math.sqrt(1.0 - _E2 * sp * sp)
    x = (n0 + h0_m) * cp * cl - sl * east_m - sp * cl * north_m + cp * cl * up_m
    y = (n0 + h0_m) * cp * sl + cl * east_m - sp * sl * north_m + cp * sl * up_m
    z = (n0 * (1.0 - _E2) + h0_m) * sp + cp * north_m + sp * up_m
    p = math.hypot(x, y)
    theta = math.atan2(z * _A, p * _B)
    st, ct = math.sin(theta), math.cos(theta)
    phi = math.atan2(z + _EP2 * _B * st * st * st, p - _E2 * _A * ct * ct * ct)
    sphi = math.sin(phi)
    n = _A / math.sqrt(1.0 - _E2 * sphi * sphi)
    h = p / math.cos(phi) - n
    return math.degrees(phi), math.degrees(math.atan2(y, x)), h


@dataclass(frozen=True)
class VectorNED:
    """A displacement or velocity in north/east/down metres (or metres per second).

    Parameters
    ----------
    north, east : float
        Horizontal components (m or m/s).
    down : float, default 0
        Vertical component, positive **down** (so climbing at 2 m/s is ``down=-2``).
    """

    north: float
    east: float
    down: float = 0.0

    def hypot(self, ignore_down: bool = False) -> float:
        """Length of the vector (horizontal length only with ``ignore_down=True``)."""
        if ignore_down:
            return math.hypot(self.north, self.east)
        return math.sqrt(self.north * self.north + self.east * self.east + self.down * self.down)

    def norm(self) -> VectorNED:
        """The unit vector in the same direction (the zero vector stays zero)."""
        length = self.hypot()
        if length == 0.0:
            return VectorNED(0.0, 0.0, 0.0)
        return VectorNED(self.north / length, self.east / length, self.down / length)

    def rotate_by_angle(self, angle_deg: float) -> VectorNED:
        """Rotate the horizontal part by *angle_deg* **counter-clockwise** seen from above.

        (aerpawlib's convention: ``VectorNED(1, 0).rotate_by_angle(90)`` points west.)
        """
        a = math.radians(angle_deg)
        c, s = math.cos(a), math.sin(a)
        return VectorNED(self.north * c + self.east * s, self.east * c - self.north * s, self.down)

    def heading_deg(self) -> float:
        """Direction of the horizontal part in degrees clockwise from north, in [0, 360)."""
        return math.degrees(math.atan2(self.east, self.north)) % 360.0

    def __add__(self, other: VectorNED) -> VectorNED:
        if not isinstance(other, VectorNED):
            return NotImplemented
        return VectorNED(self.north + other.north, self.east + other.east, self.down + other.down)

    def __sub__(self, other: VectorNED) -> VectorNED:
        if not isinstance(other, VectorNED):
            return NotImplemented
        return VectorNED(self.north - other.north, self.east - other.east, self.down - other.down)

    def __mul__(self, k: float) -> VectorNED:
        if not isinstance(k, (int, float)):
            return NotImplemented
        return VectorNED(self.north * k, self.east * k, self.down * k)

    __rmul__ = __mul__

    def __neg__(self) -> VectorNED:
        return VectorNED(-self.north, -self.east, -self.down)


@dataclass(frozen=True)
class Coordinate:
    """A WGS84 position with an altitude relative to the home point.

    Parameters
    ----------
    lat : float
        Latitude in degrees.
    lon : float
        Longitude in degrees.
    alt : float, default 0
        Metres above the home (take-off) point.
    """

    lat: float
    lon: float
    alt: float = 0.0

    def _enu_of(self, other: Coordinate) -> tuple[float, float, float]:
        e, n, u = pymap3d.geodetic2enu(other.lat, other.lon, other.alt, self.lat, self.lon, self.alt)
        return float(e), float(n), float(u)

    def ground_distance(self, other: Coordinate) -> float:
        """Horizontal distance to *other* in metres (altitudes ignored)."""
        e, n, _ = self._enu_of(Coordinate(other.lat, other.lon, self.alt))
        return math.hypot(e, n)

    def distance(self, other: Coordinate) -> float:
        """Straight-line (3-D) distance to *other* in metres."""
        e, n, _ = self._enu_of(Coordinate(other.lat, other.lon, self.alt))
        return math.sqrt(e * e + n * n + (other.alt - self.alt) ** 2)

    def bearing(self, other: Coordinate) -> float:
        """Initial bearing to *other*, degrees clockwise from north in [0, 360)."""
        e, n, _ = self._enu_of(Coordinate(other.lat, other.lon, self.alt))
        return math.degrees(math.atan2(e, n)) % 360.0

    def __add__(self, v: VectorNED) -> Coordinate:
        if not isinstance(v, VectorNED):
            return NotImplemented
        lat, lon, _ = enu_to_geodetic(v.east, v.north, 0.0, self.lat, self.lon, self.alt)
        return Coordinate(lat, lon, self.alt - v.down)

    def __sub__(self, other):
        if isinstance(other, VectorNED):
            return self + (-other)
        if isinstance(other, Coordinate):
            # displacement that takes *other* to *self*
            e, n, _ = other._enu_of(Coordinate(self.lat, self.lon, other.alt))
            return VectorNED(n, e, other.alt - self.alt)
        return NotImplemented

    def to_json(self) -> dict:
        """``{"lat": ..., "lon": ..., "alt": ...}`` with plain floats."""
        return {"lat": float(self.lat), "lon": float(self.lon), "alt": float(self.alt)}
