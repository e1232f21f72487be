"""An example strategy to start your own from: a lawnmower sweep and a power-weighted centroid.

It flies lanes ``lane_m`` apart across the UAV area (east-west first, then north-south until
the time is up) at ``alt_m`` and ``speed_mps``, keeps the position of every locked reading, and
after each lane reports the centroid of the strongest ``top_fraction`` of those readings,
weighted by their linear power, with the weighted spread of the positions as its 90 % radius.

It is deliberately simple (no channel model, no planning): a readable baseline that shows the
whole contract of :class:`search.strategy.Strategy`. Run it from the repository root::

    PYTHONPATH=docs/examples foxhunt mission --strategy centroid_sweep:CentroidSweep --fidelity measurement
    PYTHONPATH=docs/examples foxhunt mission --strategy centroid_sweep:CentroidSweep --option lane_m=30

Options (strings accepted, as ``--option KEY=VALUE``): ``alt_m`` (40), ``lane_m`` (40),
``speed_mps`` (8), ``top_fraction`` (0.05), ``margin_m`` (5: how far inside the fence the lanes
stay).
"""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import LineString

from search.errors import ConfigError
from search.estimators.sampling import parse_options
from search.strategy import MeasurementRecord, Strategy, check_flight_limits

__all__ = ["CentroidSweep"]

_DEFAULTS = {"alt_m": 40.0, "lane_m": 40.0, "speed_mps": 8.0, "top_fraction": 0.05, "margin_m": 5.0}


class CentroidSweep(Strategy):
    """Lawnmower lanes and a power-weighted centroid of the strongest readings."""

    name = "centroid_sweep"

    def __init__(self, field, rng: np.random.Generator, **options) -> None:
        super().__init__(field, rng, **options)
        # the strategies' shared checks: unknown keys, non-numbers and nan/inf; the field's rules
        opts = parse_options("centroid_sweep", options, _DEFAULTS)
        check_flight_limits("centroid_sweep", field, opts["alt_m"], opts["speed_mps"])
        if not all(v > 0 for v in opts.values()) or opts["top_fraction"] > 1:
            raise ConfigError(f"centroid_sweep strategy: options must be > 0, top_fraction <= 1: {opts}")
        self.opts = opts
        self.readings: list[tuple[float, float, float]] = []   # (east_m, north_m, power_db), locked only

    def on_measurement(self, m: MeasurementRecord) -> None:
        # called with every sounder period; an unlocked reading is the noise, not the rover
        if m.locked and math.isfinite(m.power_db):
            self.readings.append((m.east_m, m.north_m, m.power_db))

    def _lanes(self, along_east: bool) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """Lane end points inside the fence (shrunk by ``margin_m``), alternating direction."""
        area = self.field.uav_area.buffer(-self.opts["margin_m"])
        x0, y0, x1, y1 = area.bounds
        lo, hi = (y0, y1) if along_east else (x0, x1)
        lanes = []
        for k, c in enumerate(np.arange(lo + self.opts["lane_m"] / 2, hi, self.opts["lane_m"])):
            line = LineString([(x0 - 1, c), (x1 + 1, c)] if along_east else [(c, y0 - 1), (c, y1 + 1)])
            cut = line.intersection(area)
            if cut.is_empty or cut.length < 1.0:
                continue
            a, b = cut.coords[0], cut.coords[-1]   # a convex area: one segment
            lanes.append((a, b) if k % 2 == 0 else (b, a))
        return lanes

    def _estimate(self, mission) -> None:
        if not self.readings:
            return
        r = np.asarray(self.readings)
        keep = r[r[:, 2] >= np.quantile(r[:, 2], 1.0 - self.opts["top_fraction"])]
        w = 10.0 ** ((keep[:, 2] - keep[:, 2].max()) / 10.0)
        east, north = np.average(keep[:, 0], weights=w), np.average(keep[:, 1], weights=w)
        spread = math.sqrt(np.average((keep[:, 0] - east) ** 2 + (keep[:, 1] - north) ** 2, weights=w))
        c = self.field.to_coordinate(east, north)
        mission.report_estimate(c.lat, c.lon, radius90_m=max(2.15 * spread, 10.0))  # 2.15 sd: 90 % in 2-D

    async def run(self, drone, mission) -> None:
        await drone.takeoff(self.opts["alt_m"])          # the search clock starts here
        await drone.set_groundspeed(self.opts["speed_mps"])
        along_east = True
        while mission.time_left_s > 5.0:
            for start, end in self._lanes(along_east):
                for east, north in (start, end):
                    target = self.field.to_coordinate(east, north, self.opts["alt_m"])
                    if mission.time_left_s < 5.0:
                        return
                    await drone.goto_coordinates(target, tolerance=2.0)
                self._estimate(mission)
            along_east = not along_east
