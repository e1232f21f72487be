"""The UNT team's 2023 strategy: recursive perimeter sweeps with buffered power and line intersection.

Reproduced from the challenge paper's description of the team's method:

1. The first search rectangle is the overlap of the UAV area and the rover area (shapely
   intersection; its bounding box, shrunk by ``margin_m`` so the sweep stays inside the fence).
   A corner the fence does not cover (a field not aligned with east/north) is pulled to the
   nearest point of that shrunk overlap, so the sweep follows the overlap's sides instead.
2. A perimeter sweep flies the rectangle's four sides, starting at the corner nearest the UAV.
   Power is sampled every 0.2 s; each buffer of 8 samples (1.6 s) is averaged and tied to the
   mean position of its samples. The strongest buffer of each side is kept.
3. The line through the south and north sides' strongest points and the line through the west and
   east sides' strongest points are intersected (shapely); the intersection is the estimate.
4. The corner of the rectangle nearest the strongest buffer of the whole sweep and the rectangle's
   centre span the next rectangle (a quadrant); the sweep repeats inside it, down to ``min_side_m``.
   When the recursion ends, the last intersection stays the estimate; the UAV hovers.

The sweep speed is ``speed_mps``, lowered on small rectangles so each side still gets
``min_buffers`` full buffers. The 90 % radius reported is half the rectangle's diagonal.
If no sweep has finished 2 s before the fast deadline, the strongest buffer so far is reported
(so the fast estimate is never missing; with the defaults the first sweep ends well before it),
or the overlap's centre if not one buffer has been filled.

Options (strings accepted): ``alt_m`` (30), ``speed_mps`` (7), ``margin_m`` (3), ``min_side_m``
(15), ``every_s`` (0.2), ``buffer`` (8), ``min_buffers`` (3).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import shapely
from shapely.geometry import LineString, Point

from search.errors import ConfigError, SafetyViolation
from search.estimators.sampling import Sampler, clamp_to_area, parse_options
from search.strategy import MeasurementRecord, Strategy, check_flight_limits

__all__ = ["Rect", "UntStrategy", "buffered_means", "next_quadrant", "sweep_intersection"]

_DEFAULTS = {"alt_m": 30.0, "speed_mps": 7.0, "margin_m": 3.0, "min_side_m": 15.0, "every_s": 0.2,
             "buffer": 8.0, "min_buffers": 3.0}


class Rect:
    """An axis-aligned search rectangle in ENU metres (x = east, y = north)."""

    __slots__ = ("x0", "x1", "y0", "y1")

    def __init__(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.x0, self.x1 = min(x0, x1), max(x0, x1)
        self.y0, self.y1 = min(y0, y1), max(y0, y1)

    @property
    def corners(self) -> list[tuple[float, float]]:
        """SW, SE, NE, NW (counter-clockwise)."""
        return [(self.x0, self.y0), (self.x1, self.y0), (self.x1, self.y1), (self.x0, self.y1)]

    @property
    def centre(self) -> tuple[float, float]:
        return 0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1)

    @property
    def min_side_m(self) -> float:
        return min(self.x1 - self.x0, self.y1 - self.y0)

    @property
    def half_diagonal_m(self) -> float:
        return 0.5 * math.hypot(self.x1 - self.x0, self.y1 - self.y0)

    def side_of(self, a: tuple[float, float], b: tuple[float, float]) -> str:
        """Which side ('south', 'east', 'north', 'west') the leg from corner *a* to corner *b* is."""
        if abs(a[1] - b[1]) < 1e-9:
            return "south" if abs(a[1] - self.y0) < 1e-9 else "north"
        return "west" if abs(a[0] - self.x0) < 1e-9 else "east"

    def __repr__(self) -> str:
        return f"Rect({self.x0:.1f}, {self.y0:.1f}, {self.x1:.1f}, {self.y1:.1f})"


def buffered_means(rows: list[tuple], size: int) -> list[tuple[float, float, float]]:
    """Average consecutive full buffers of *size* rows: ``[(east_m, north_m, mean power_db), ...]``.

    *rows* are the sampler's ``(t, e, n, u, power, quality)``; a last, partial buffer is dropped
    (the team's buffer only produced a value when it held *size* samples).
    """
    out = []
    for k in range(len(rows) // size):
        chunk = np.asarray(rows[k * size:(k + 1) * size], dtype=np.float64)
        out.append((float(chunk[:, 1].mean()), float(chunk[:, 2].mean()), float(chunk[:, 4].mean())))
    return out


def sweep_intersection(best: dict[str, tuple[float, float, float]]) -> tuple[float, float] | None:
    """Intersection of the south-north and west-east lines through the sides' strongest points.

    Returns ``None`` when a side has no point or the two segments do not cross (then the caller
    falls back to the mean of the points).
    """
    if not all(k in best for k in ("south", "north", "west", "east")):
        return None
    vertical = LineString([best["south"][:2], best["north"][:2]])
    horizontal = LineString([best["west"][:2], best["east"][:2]])
    hit = vertical.intersection(horizontal)
    if hit.is_empty:
        return None
    if not isinstance(hit, Point):   # collinear overlap (degenerate): its centre
        hit = hit.centroid
    return float(hit.x), float(hit.y)


def next_quadrant(rect: Rect, strongest: tuple[float, float]) -> Rect:
    """The quadrant between the corner nearest *strongest* and the rectangle's centre."""
    corner = min(rect.corners, key=lambda c: math.hypot(c[0] - strongest[0], c[1] - strongest[1]))
    cx, cy = rect.centre
    return Rect(corner[0], corner[1], cx, cy)


class UntStrategy(Strategy):
    """UNT's recursive perimeter sweep (see the module docstring)."""

    name = "unt"

    def __init__(self, field, rng: np.random.Generator, **options) -> None:
        super().__init__(field, rng, **options)
        o = parse_options("unt", options, _DEFAULTS, integers=("buffer", "min_buffers"))
        check_flight_limits("unt", field, o["alt_m"], o["speed_mps"])
        for key in ("every_s", "min_side_m"):
            if not o[key] > 0:
                raise ConfigError(f"unt strategy: {key} must be > 0")
        if o["buffer"] < 1 or o["buffer"] != int(o["buffer"]) or o["min_buffers"] < 1:
            raise ConfigError("unt strategy: buffer and min_buffers must be integers >= 1")
        self.o = o
        self.buffer = int(o["buffer"])
        overlap = field.uav_area.intersection(field.rover_area)
        if overlap.is_empty or overlap.area <= 0:
            raise ConfigError(f"unt strategy: the UAV and rover areas of field {field.name} do not overlap")
        # the sweep rectangle: the overlap's box, kept inside the fence by the margin
        inner = field.uav_area.buffer(-o["margin_m"]).intersection(overlap.buffer(-o["margin_m"]))
        if inner.is_empty:
            raise ConfigError(f"unt strategy: margin_m={o['margin_m']} leaves no overlap to sweep")
        self.first_rect = Rect(*inner.bounds)
        self._inner = inner   # where a corner outside the fence is pulled to (a rotated field's box)
        self._fence = field.uav_area.buffer(-0.5)
        shapely.prepare(self._fence)
        c = inner.centroid
        if not inner.covers(c):   # a non-convex overlap: a point inside it instead
            c = inner.representative_point()
        self.centre = (float(c.x), float(c.y))   # the estimate while no buffer exists
        self.sampler = Sampler(every_s=o["every_s"])
        self._all_buffers: list[tuple[float, float, float]] = []
        self._open: list[tuple] = []   # rows of the side being flown (for the fast-deadline fallback)
        self._mission = None
        self._reported = False
        self.sweeps: list[dict] = []   # per sweep: rect, best per side, intersection, strongest

    # -- measurements -------------------------------------------------------------------
    def on_measurement(self, m: MeasurementRecord) -> None:
        self.sampler.add(m)
        mission = self._mission
        if (mission is not None and not self._reported and m.t_s >= mission.fast_deadline_s - 2.0
                and m.t_s > 0):
            self._fallback_report(mission)

    def _fallback_report(self, mission) -> None:
        rows = list(self.sampler.rows or [])
        cands = self._all_buffers + buffered_means(rows, self.buffer)
        # no full buffer yet (the UAV could not fly a side): the overlap's centre, not nothing
        e, n, _ = max(cands, key=lambda b: b[2]) if cands else (*self.centre, 0.0)
        self._report(mission, e, n, self.first_rect.half_diagonal_m)

    def _report(self, mission, e: float, n: float, radius_m: float) -> None:
        c = self.field.to_coordinate(e, n, 0.0)
        mission.report_estimate(c.lat, c.lon, radius_m)
        self._reported = True

    # -- flight -------------------------------------------------------------------------
    def _waypoint(self, e: float, n: float) -> tuple[float, float]:
        """A sweep corner, or the nearest point of the swept overlap when the fence does not cover it.

        On a field aligned with east/north the box's corners lie inside the fence and are flown
        as they are; on a rotated one they lie outside and are pulled in (the sweep then follows
        the overlap's sides).
        """
        if self._fence.covers(Point(e, n)):
            return e, n
        return clamp_to_area(self._inner, e, n, 0.0)

    async def _goto(self, drone, e: float, n: float) -> None:
        e, n = self._waypoint(e, n)
        target = self.field.to_coordinate(e, n, self.o["alt_m"])
        if not self._fence.covers(Point(e, n)) or not drone.can_goto(target):
            return   # never ask for a point, or a path, outside the fence
        try:
            await drone.goto_coordinates(target, tolerance=1.0)
        except SafetyViolation:
            pass

    async def _sweep(self, drone, rect: Rect) -> dict:
        """Fly the perimeter of *rect* from its corner nearest the UAV; strongest buffer per side."""
        e, n, _ = drone.enu
        corners = rect.corners
        start = min(range(4), key=lambda i: math.hypot(corners[i][0] - e, corners[i][1] - n))
        order = [corners[(start + i) % 4] for i in range(5)]
        side_len = rect.min_side_m
        speed = min(self.o["speed_mps"],
                    max(1.0, side_len / (self.o["min_buffers"] * self.buffer * self.o["every_s"])))
        await drone.set_groundspeed(self.o["speed_mps"])
        await self._goto(drone, *order[0])
        await drone.set_groundspeed(speed)
        best: dict[str, tuple[float, float, float]] = {}
        for a, b in itertools.pairwise(order):
            self.sampler.open()
            await self._goto(drone, *b)
            buffers = buffered_means(self.sampler.close(), self.buffer)
            self._all_buffers.extend(buffers)
            if buffers:
                best[rect.side_of(a, b)] = max(buffers, key=lambda x: x[2])
        return best

    async def run(self, drone, mission) -> None:
        self._mission = mission
        await drone.takeoff(self.o["alt_m"])
        rect = self.first_rect
        while mission.time_left_s > 5.0:
            best = await self._sweep(drone, rect)
            if not best:
                break
            hit = sweep_intersection(best)
            if hit is None:
                pts = np.asarray([v[:2] for v in best.values()])
                hit = (float(pts[:, 0].mean()), float(pts[:, 1].mean()))
            strongest = max(best.values(), key=lambda v: v[2])
            self.sweeps.append({"rect": rect, "best": best, "intersection": hit, "strongest": strongest[:2]})
            self._report(mission, hit[0], hit[1], rect.half_diagonal_m)
            nxt = next_quadrant(rect, strongest[:2])
            if nxt.min_side_m < self.o["min_side_m"]:
                break
            rect = nxt
        while mission.time_left_s > 1.0:   # recursion over: hold position until the end
            await mission.sleep(min(5.0, mission.time_left_s))
