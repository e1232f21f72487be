"""Measurement windows and geometry helpers shared by the baseline strategies."""

from __future__ import annotations

import math

import numpy as np
import shapely
import shapely.ops
from shapely.geometry import LineString

from search.errors import ConfigError, SafetyViolation

__all__ = ["Sampler", "parse_options", "clamp_to_area", "rect_bounds", "best_row", "fence_route", "goto_inside"]


class Sampler:
    """Collects (t, e, n, u, power, quality) rows while open; optionally decimated to ``every_s``.

    Decimation keeps a schedule: a reading is kept when it is at or past the next scheduled time,
    which then advances by ``every_s`` from the previous *scheduled* time (not from the reading's,
    which would stretch the interval to the next whole sounder period: 0.229 s instead of 0.2 s
    at 32.76 ms). So the kept readings are ``every_s`` apart on average. A reading more than
    ``every_s`` late (a pause in the readings, or the first one) restarts the schedule from its
    own time, so a pause is not followed by a burst of catch-up samples.
    """

    def __init__(self, every_s: float = 0.0) -> None:
        self.every_s = every_s
        self.rows: list[tuple[float, float, float, float, float, float]] | None = None
        self._next_t = -math.inf

    def open(self) -> None:
        self.rows = []
        self._next_t = -math.inf

    def close(self) -> list[tuple[float, float, float, float, float, float]]:
        rows, self.rows = self.rows or [], None
        return rows

    def add(self, m) -> None:
        if self.rows is None:
            return
        if self.every_s > 0:
            if m.t_s < self._next_t - 1e-9:
                return
            if m.t_s - self._next_t >= self.every_s - 1e-9:   # first reading, or after a pause: restart
                self._next_t = m.t_s + self.every_s
            else:                                               # on schedule: keep the grid
                self._next_t += self.every_s
        self.rows.append((m.t_s, m.east_m, m.north_m, m.up_m, m.power_db, m.quality_db))


def parse_options(name: str, options: dict, defaults: dict[str, float],
                  integers: tuple[str, ...] | frozenset[str] = ()) -> dict[str, float]:
    """Numeric options with defaults; unknown keys, non-numbers and non-finite values raise ConfigError.

    Options named in *integers* must also be whole numbers (they stay floats in the result).
    """
    unknown = set(options) - set(defaults)
    if unknown:
        raise ConfigError(f"{name} strategy: unknown option(s) {', '.join(sorted(unknown))} "
                          f"(known: {', '.join(defaults)})")
    out = {}
    for k, d in defaults.items():
        try:
            out[k] = float(options.get(k, d))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{name} strategy: option {k}={options[k]!r} is not a number") from exc
        # nan slips through every `not x > 0` style range check and inf through most
        if not math.isfinite(out[k]):
            raise ConfigError(f"{name} strategy: option {k}={options.get(k, d)!r} is not a finite number")
        if k in integers and out[k] != int(out[k]):
            raise ConfigError(f"{name} strategy: option {k}={options.get(k, d)!r} is not a whole number")
    return out


def clamp_to_area(area, e: float, n: float, margin_m: float = 3.0) -> tuple[float, float]:
    """The point itself if inside ``area`` shrunk by *margin_m*, else the nearest point of it."""
    inner = area.buffer(-margin_m)
    p = shapely.Point(e, n)
    if inner.covers(p):
        return e, n
    q = shapely.ops.nearest_points(inner, p)[0]
    return float(q.x), float(q.y)


def rect_bounds(area) -> tuple[float, float, float, float]:
    """Bounding box (xmin, ymin, xmax, ymax) of an area."""
    return tuple(float(v) for v in area.bounds)  # type: ignore[return-value]


def best_row(rows) -> tuple[float, float, float] | None:
    """(e, n, power) of the strongest row, or None."""
    if not rows:
        return None
    a = np.asarray(rows)
    k = int(np.argmax(a[:, 4]))
    return float(a[k, 1]), float(a[k, 2]), float(a[k, 4])


def fence_route(drone, field, e: float, n: float, alt_m: float,
                margin_m: float = 1.0) -> list[tuple[float, float]]:
    """Waypoints (ENU) towards (e, n) whose legs the safety checker accepts from where the UAV is.

    ``[(e, n)]`` when the straight leg is accepted (``drone.can_goto``: always, for a target
    inside a convex fence); else through one dog-leg corner, ``(e, n_now)`` or ``(e_now, n)``,
    whose first leg is accepted and whose second stays *margin_m* inside the UAV area (room for
    the arrival tolerance: the leg around a non-convex fence's notch); else the farthest point of
    the straight leg that is accepted, or ``[]`` when that is under a metre away.
    """
    def can(pe: float, pn: float) -> bool:
        return drone.can_goto(field.to_coordinate(pe, pn, alt_m))

    if can(e, n):
        return [(e, n)]
    e0, n0, _ = drone.enu
    inner = field.uav_area.buffer(-margin_m)
    for ce, cn in ((e, n0), (e0, n)):
        if math.hypot(ce - e0, cn - n0) > 1e-6 and can(ce, cn) and inner.covers(LineString([(ce, cn), (e, n)])):
            return [(ce, cn), (e, n)]
    lo, hi = 0.0, 1.0   # the accepted part of the straight leg grows with the fraction: bisect
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if can(e0 + mid * (e - e0), n0 + mid * (n - n0)):
            lo = mid
        else:
            hi = mid
    if lo * math.hypot(e - e0, n - n0) < 1.0:
        return []
    return [(e0 + lo * (e - e0), n0 + lo * (n - n0))]


async def goto_inside(drone, field, e: float, n: float, alt_m: float, tolerance: float = 1.0) -> bool:
    """Fly :func:`fence_route` to (e, n) at *alt_m*; whether the last waypoint is (e, n) itself.

    Never commands a leg the safety checker would reject (no violation is counted for one).
    """
    route = fence_route(drone, field, e, n, alt_m, margin_m=max(1.0, tolerance))
    for pe, pn in route:
        target = field.to_coordinate(pe, pn, alt_m)
        if not drone.can_goto(target):
            return False
        try:
            await drone.goto_coordinates(target, tolerance=tolerance)
        except SafetyViolation:   # pragma: no cover - can_goto said yes
            return False
    return bool(route) and route[-1] == (e, n)
