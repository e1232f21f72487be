"""The safety checker: AERPAW's rules between a strategy's commands and the vehicle.

Like AERPAW's safety checker it vets every command *before* the vehicle executes it and rejects
one that would

* put the target, or the straight path to it, outside the UAV area (``uav_area``, with a
  ``tolerance_m`` of GPS slack so the home point on the fence line is usable);
* leave the allowed altitude band (``min_alt_m``..``max_alt_m``, 20-110 m for AFAR), except the
  take-off climb and the landing;
* exceed the speed limit (``max_speed_mps``, 10 m/s for AFAR);
* carry a non-finite number (NaN or infinity in a position, velocity, heading, altitude or
  duration) or a negative duration: the vehicle would fly to, or become, NaN.

Command altitudes are compared with the band within :data:`ALT_TOLERANCE_M` (1 micrometre): a
point built with ``Field.to_coordinate(e, n, 20)`` comes back from ``Field.coordinate_to_enu``
about 1e-9 m low, and the legal floor must stay usable.

While flying it also watches the vehicle: a velocity command whose stopping point would cross the
fence or the altitude band is cut short (the vehicle brakes and holds) and counts as a violation;
being outside the area or band counts once per excursion. Every rejection and event is kept in
:attr:`SafetyChecker.violations`; a mission with at least one is flagged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import shapely
from shapely.geometry import LineString

from .field import Field
from .vehicle import Vehicle

__all__ = ["ALT_TOLERANCE_M", "Violation", "SafetyChecker"]

ALT_TOLERANCE_M = 1e-6
"""Round-off slack (m) on the altitude band in command checks (geodetic round trips lose ~1e-9 m)."""


def _finite(*values: float) -> bool:
    """Whether every value is a finite number (NaN compares False with everything, so check first)."""
    return all(math.isfinite(v) for v in values)


def _fmt(values) -> str:
    return "(" + ", ".join(f"{float(v) + 0.0:g}" for v in values) + ")"   # + 0.0: no "-0"


@dataclass(frozen=True)
class Violation:
    """One safety event: when (search clock, s), which command or check, and why."""

    t_s: float
    command: str
    reason: str

    def to_dict(self) -> dict:
        return {"t_s": round(float(self.t_s), 4), "command": self.command, "reason": self.reason}


class SafetyChecker:
    """Vets commands against a field's limits and counts violations (see the module docstring).

    Parameters
    ----------
    field : Field
        Supplies ``uav_area``, ``min_alt_m``, ``max_alt_m`` and ``max_speed_mps``.
    tolerance_m : float, default 1.0
        Horizontal slack on the fence (the AFAR home point sits 0.1 m outside its UAV area).
    alt_tolerance_m : float, default 0.5
        Vertical slack on the altitude band for the monitor (commands get only the round-off
        slack :data:`ALT_TOLERANCE_M`).
    """

    def __init__(self, field: Field, *, tolerance_m: float = 1.0, alt_tolerance_m: float = 0.5) -> None:
        self.field = field
        self.tolerance_m = float(tolerance_m)
        self.alt_tolerance_m = float(alt_tolerance_m)
        self._area = field.uav_area.buffer(self.tolerance_m) if self.tolerance_m > 0 else field.uav_area
        shapely.prepare(self._area)
        self.violations: list[Violation] = []
        self._outside = False

    # ---- pure checks (no counting) --------------------------------------------------------
    def area_covers(self, east_m: float, north_m: float) -> bool:
        """Whether a point is inside the (tolerance-grown) UAV area."""
        return bool(shapely.contains_xy(self._area, east_m, north_m)) or bool(
            self._area.covers(shapely.Point(east_m, north_m)))

    def in_band(self, up_m: float) -> bool:
        """Whether a commanded altitude lies in the band, within :data:`ALT_TOLERANCE_M`."""
        f = self.field
        return f.min_alt_m - ALT_TOLERANCE_M <= up_m <= f.max_alt_m + ALT_TOLERANCE_M

    def goto_problem(self, start: tuple[float, float, float], target: tuple[float, float, float],
                     speed_mps: float, *, alt_m: float | None = None) -> str | None:
        """Why a goto from *start* to *target* (ENU) at *speed_mps* would be rejected, or None.

        *alt_m* is the target's altitude above home when the command gave one (a
        :class:`~search.geo.Coordinate`'s ``alt``, what the autopilot holds); the band applies to
        it. ENU up lies below it by the earth's curvature, 7 mm at 300 m from home, so a
        hand-built ``Coordinate(lat, lon, 20)`` there is legal. Default: the target's up.
        """
        f = self.field
        te, tn, tu = target
        alt = tu if alt_m is None else alt_m
        if not _finite(te, tn, tu, alt):
            return f"target {_fmt(target)} is not finite"
        if not _finite(speed_mps):
            return f"speed {speed_mps!r} m/s is not finite"
        if not self.in_band(alt):
            return f"target altitude {alt:.1f} m outside {f.min_alt_m:g}-{f.max_alt_m:g} m"
        if speed_mps > f.max_speed_mps + 1e-9:
            return f"speed {speed_mps:.2f} m/s over the {f.max_speed_mps:g} m/s limit"
        if not self.area_covers(te, tn):
            return f"target ({te:.1f} E, {tn:.1f} N) outside the UAV area"
        if (start[0], start[1]) != (te, tn) and not self._area.covers(LineString([start[:2], (te, tn)])):
            return "path to the target leaves the UAV area"
        return None

    def velocity_problem(self, start: tuple[float, float, float], velocity_enu: tuple[float, float, float],
                         duration_s: float | None) -> str | None:
        """Why a velocity command would be rejected up front, or None."""
        f = self.field
        ve, vn, vu = velocity_enu
        if not _finite(ve, vn, vu):
            return f"velocity {_fmt(velocity_enu)} m/s (E, N, U) is not finite"
        if duration_s is not None and not (_finite(duration_s) and duration_s >= 0):
            # a negative duration would also run the path check backwards
            return f"duration {duration_s!r} s must be finite and >= 0"
        speed = (ve * ve + vn * vn) ** 0.5
        if speed > f.max_speed_mps + 1e-9:
            return f"speed {speed:.2f} m/s over the {f.max_speed_mps:g} m/s limit"
        if duration_s is not None:
            end = (start[0] + ve * duration_s, start[1] + vn * duration_s, start[2] + vu * duration_s)
            if not self.in_band(end[2]):
                return f"altitude after {duration_s:g} s would be {end[2]:.1f} m, outside {f.min_alt_m:g}-{f.max_alt_m:g} m"
            if not self._area.covers(LineString([start[:2], end[:2]])) and speed > 0:
                return f"path over {duration_s:g} s leaves the UAV area"
        return None

    def takeoff_problem(self, alt_m: float, airborne: bool) -> str | None:
        """Why a take-off to *alt_m* would be rejected, or None."""
        f = self.field
        if airborne:
            return "already airborne"
        if not _finite(alt_m):
            return f"take-off altitude {alt_m!r} m is not finite"
        if not self.in_band(alt_m):
            return f"take-off altitude {alt_m:.1f} m outside {f.min_alt_m:g}-{f.max_alt_m:g} m"
        return None

    def heading_problem(self, heading_deg: float) -> str | None:
        """Why a heading command (degrees, any finite value: it is taken modulo 360) would be rejected, or None."""
        if not _finite(heading_deg):
            return f"heading {heading_deg!r} deg is not finite"
        return None

    # ---- counting -------------------------------------------------------------------------
    def reject(self, t_s: float, command: str, reason: str) -> Violation:
        """Record a rejected command and return the record."""
        v = Violation(t_s, command, reason)
        self.violations.append(v)
        return v

    def monitor(self, vehicle: Vehicle, t_s: float, *, climbing: bool) -> None:
        """Per-step watch: brake a velocity command before the fence; count excursions.

        *climbing* is true during the take-off climb (the altitude floor does not apply yet).
        """
        if not vehicle.airborne or vehicle.mode == "land":
            self._outside = False
            return
        f = self.field
        if vehicle.mode == "velocity":
            se, sn, su = vehicle.stopping_point()
            lookahead_e, lookahead_n = se + vehicle.ve * 0.1, sn + vehicle.vn * 0.1
            low = su < f.min_alt_m and vehicle.vu < 0
            high = su > f.max_alt_m and vehicle.vu > 0
            if not self.area_covers(lookahead_e, lookahead_n) or low or high:
                vehicle.hold()
                where = "altitude band" if (low or high) else "UAV area"
                self.violations.append(Violation(t_s, "set_velocity", f"velocity would leave the {where}; braked and holding"))
        outside = not self.area_covers(vehicle.e, vehicle.n)
        if not climbing:
            tol = self.alt_tolerance_m
            outside = outside or not (f.min_alt_m - tol <= vehicle.u <= f.max_alt_m + tol)
        if outside and not self._outside:
            self.violations.append(Violation(t_s, "monitor", f"vehicle outside the UAV area or altitude band at "
                                                             f"({vehicle.e:.1f} E, {vehicle.n:.1f} N, {vehicle.u:.1f} m)"))
        self._outside = outside

    @property
    def count(self) -> int:
        """Number of violations so far."""
        return len(self.violations)
