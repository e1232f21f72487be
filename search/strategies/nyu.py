"""The NYU team's 2023 strategies, reproduced from the paper and the team's description.

``nyu_early`` (:class:`NyuEarlyStrategy`): the annealed hill-climb. At 30 m, fly along N/E/S/W;
a step is ``clip(20 exp(-k/5) (10+m)/10 * 40 m * bound_factor, 2.5, 100)`` with ``k`` the total
steps and ``m`` the steps already taken on the current heading (momentum); measure 5 s after each
step, keep going while the power does not drop, else turn right 90 degrees and remember a
"boundary" in that direction (``bound_factor`` 0.5 when the step would cross it). Estimate: the
best point.

``nyu`` (:class:`NyuStrategy`, the final version): at 50 m, sweep the south edge then the west
edge of the UAV area sampling every 0.2 s; the best longitude (south sweep) and latitude (west
sweep) give the first estimate. If that point lies within 2 % of the north or west edge, the
rover may be outside: fly 100 m legs perpendicular to the edge, fit power linearly against
distance (RSS-to-distance regression, its intercept/slope calibrated on the twin's free-space
law) and extrapolate past the edge. Then Bayesian optimisation with the ``bayesian-optimization``
package (UCB, kappa = 1, GP kernel Matern(nu=1.5) + WhiteKernel): fly to each suggestion,
register the last and the best sample of the leg. Estimate: the best observed point.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from search.errors import SafetyViolation
from search.estimators.sampling import Sampler, best_row, clamp_to_area, parse_options, rect_bounds
from search.strategy import MeasurementRecord, Strategy

__all__ = ["NyuEarlyStrategy", "NyuStrategy"]

_HEADINGS = {0.0: (0.0, 1.0), 90.0: (1.0, 0.0), 180.0: (0.0, -1.0), 270.0: (-1.0, 0.0)}


class NyuEarlyStrategy(Strategy):
    """NYU's early, annealed hill-climb (see the module docstring)."""

    name = "nyu_early"

    def __init__(self, field, rng: np.random.Generator, **options) -> None:
        super().__init__(field, rng, **options)
        self.o = parse_options("nyu_early", options, {"alt_m": 30.0, "dwell_s": 5.0, "speed_mps": 8.0,
                                                      "heading_deg": 270.0})
        self.sampler = Sampler()
        self.bounds: dict[float, float] = {}   # heading -> along-axis coordinate past which power fell

    def on_measurement(self, m: MeasurementRecord) -> None:
        self.sampler.add(m)

    async def _measure(self, mission) -> float:
        self.sampler.open()
        await mission.sleep(self.o["dwell_s"])
        rows = self.sampler.close()
        return float(np.mean([r[4] for r in rows])) if rows else -math.inf

    async def run(self, drone, mission) -> None:
        o = self.o
        await drone.takeoff(o["alt_m"])
        await drone.set_groundspeed(o["speed_mps"])
        heading = o["heading_deg"] % 360.0
        k = m = 0
        best = (-math.inf, drone.position)
        previous = await self._measure(mission)
        while mission.time_left_s > o["dwell_s"] + 1:
            de, dn = _HEADINGS[heading]
            e, n, _ = drone.enu
            along = e * de + n * dn
            bf = 0.5 if heading in self.bounds and along < self.bounds[heading] <= along + 100 else 1.0
            step = float(np.clip(20 * math.exp(-k / 5) * (10 + m) / 10 * 40 * bf, 2.5, 100.0))
            te, tn = clamp_to_area(self.field.uav_area, e + step * de, n + step * dn)
            target = self.field.to_coordinate(te, tn, o["alt_m"])
            try:
                await drone.goto_coordinates(target, tolerance=1.0)
            except SafetyViolation:
                pass
            k += 1
            m += 1
            power = await self._measure(mission)
            if power > best[0]:
                best = (power, drone.position)
            mission.report_estimate(best[1].lat, best[1].lon, max(step, 2.5))
            if power < previous or math.hypot(te - e, tn - n) < 1.0:
                e2, n2, _ = drone.enu
                self.bounds[heading] = e2 * de + n2 * dn
                heading = (heading + 90.0) % 360.0
                m = 0
            previous = power


class NyuStrategy(Strategy):
    """NYU's final strategy: edge sweeps, out-of-bounds check, Bayesian optimisation."""

    name = "nyu"

    def __init__(self, field, rng: np.random.Generator, **options) -> None:
        super().__init__(field, rng, **options)
        self.o = parse_options("nyu", options, {"alt_m": 50.0, "speed_mps": 9.0, "kappa": 1.0,
                                                "edge_fraction": 0.02, "oob_leg_m": 100.0,
                                                "rss_at_1m_db": 58.0, "rss_per_m_db": 0.09})
        self.sampler = Sampler(every_s=0.2)
        self.observed: list[tuple[float, float, float]] = []   # (e, n, power) registered points
        self.best: tuple[float, float, float] | None = None

    def on_measurement(self, m: MeasurementRecord) -> None:
        self.sampler.add(m)
        if self.sampler.rows is not None and (self.best is None or m.power_db > self.best[2]) and m.up_m > 10:
            self.best = (m.east_m, m.north_m, m.power_db)

    async def _leg(self, drone, e: float, n: float) -> list:
        self.sampler.open()
        e, n = clamp_to_area(self.field.uav_area, e, n, 1.0)
        try:
            await drone.goto_coordinates(self.field.to_coordinate(e, n, self.o["alt_m"]), tolerance=2.0)
        except SafetyViolation:
            pass
        return self.sampler.close()

    def _report(self, mission, e: float, n: float, r: float) -> None:
        e, n = clamp_to_area(self.field.rover_area, e, n, 0.0)
        c = self.field.to_coordinate(e, n, 0.0)
        mission.report_estimate(c.lat, c.lon, r)

    async def run(self, drone, mission) -> None:
        o = self.o
        x0, y0, x1, y1 = rect_bounds(self.field.uav_area)
        await drone.takeoff(o["alt_m"])
        await drone.set_groundspeed(o["speed_mps"])
        # 1. south edge east -> west, then west edge south -> north
        await self._leg(drone, x1 - 1, y0 + 1)
        south = await self._leg(drone, x0 + 1, y0 + 1)
        west = await self._leg(drone, x0 + 1, y1 - 1)
        bs, bw = best_row(south), best_row(west)
        est_e = bs[0] if bs else 0.5 * (x0 + x1)
        est_n = bw[1] if bw else 0.5 * (y0 + y1)
        self._report(mission, est_e, est_n, 50.0)
        # 2. out-of-bounds check: best point within 2 % of the north or west edge
        if est_n > y1 - o["edge_fraction"] * (y1 - y0):
            est_n = await self._out_of_bounds(drone, (est_e, y1 - 1), (0.0, -1.0), y1, axis=1)
        if est_e < x0 + o["edge_fraction"] * (x1 - x0):
            est_e = await self._out_of_bounds(drone, (x0 + 1, est_n), (1.0, 0.0), x0, axis=0)
        self._report(mission, est_e, est_n, 40.0)
        # 3. Bayesian optimisation over the UAV area
        from bayes_opt import BayesianOptimization, acquisition
        from sklearn.gaussian_process.kernels import Matern, WhiteKernel

        opt = BayesianOptimization(f=None, pbounds={"x": (x0 + 1, x1 - 1), "y": (y0 + 1, y1 - 1)},
                                   acquisition_function=acquisition.UpperConfidenceBound(
                                       kappa=o["kappa"], random_state=int(self.rng.integers(2**31))),
                                   random_state=int(self.rng.integers(2**31)), verbose=0,
                                   allow_duplicate_points=True)
        opt.set_gp_params(kernel=Matern(nu=1.5) + WhiteKernel())
        for rows in (south, west):
            self._register(opt, rows)
        while mission.time_left_s > 5:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                nxt = opt.suggest()
            rows = await self._leg(drone, float(nxt["x"]), float(nxt["y"]))
            self._register(opt, rows)
            if self.observed:
                k = int(np.argmax([p for _, _, p in self.observed]))
                be, bn, _ = self.observed[k]
                if not self._oob:
                    est_e, est_n = be, bn
                self._report(mission, est_e, est_n, 20.0)

    _oob = False

    def _register(self, opt, rows) -> None:
        if not rows:
            return
        best = max(rows, key=lambda r: r[4])
        for r in (rows[-1], best):
            self.observed.append((r[1], r[2], r[4]))
            opt.register(params={"x": r[1], "y": r[2]}, target=r[4])

    async def _out_of_bounds(self, drone, start, inward, edge: float, axis: int) -> float:
        """Fly a leg perpendicular to an edge; extrapolate the rover's distance past it."""
        o = self.o
        await self._leg(drone, *start)
        rows = await self._leg(drone, start[0] + inward[0] * o["oob_leg_m"], start[1] + inward[1] * o["oob_leg_m"])
        if len(rows) < 5:
            return start[axis]
        a = np.asarray(rows)
        x = np.abs(a[:, 1 + axis] - edge)
        slope, intercept = np.polyfit(x, a[:, 4], 1)
        # the twin-calibrated RSS-to-distance line: rss = rss_at_1m - rss_per_m * distance
        dist_at_edge = max(0.0, (o["rss_at_1m_db"] - intercept) / o["rss_per_m_db"] - o["alt_m"])
        self._oob = True
        outward = -inward[axis]
        return edge + outward * min(dist_at_edge, 150.0)
