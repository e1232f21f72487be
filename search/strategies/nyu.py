"""The NYU team's 2023 strategies, reproduced from the paper and the team's description.

``nyu_early`` (:class:`NyuEarlyStrategy`): the annealed hill-climb. At 30 m, fly along N/E/S/W;
a step is ``clip(20 exp(-k/5) (10+m)/10 * 40 m * bound_factor, 2.5, 100)`` with ``k`` the total
steps and ``m`` the steps on the current heading (momentum), this step included (the team's
``go_forward`` counts the step before it sizes it: the first is k = m = 1); measure 5 s after each
step, keep going while the power does not drop, else turn right 90 degrees and remember a
"boundary" on that heading where the power fell (``bound_factor`` 0.5 when the step would cross
it). Estimate: the best point (reported after every step, its radius the last step).

``nyu`` (:class:`NyuStrategy`, the final version): at 50 m, sweep the south edge (east to west)
then the west edge (south to north) of the UAV area sampling every 0.2 s; the best longitude
(south sweep) and latitude (west sweep) give the first estimate. If that point lies within 2 % of
the north or west edge, the rover may be outside: fly a 100 m leg perpendicular to the edge and
turn each sample's power into a distance with a linear RSS-to-distance law fitted beforehand in
the digital twin (``power = 43.4 - 0.0919 * distance_m``: the 2023 twin's free-space level fitted
over 50-150 m, as the team fitted theirs in the twin), then place the rover that far past the edge
(the median over the leg): that coordinate (north for the north edge, east for the west edge)
stays there, the other follows the best observed point, as in the team's code. (Before, both
stayed at the leg's estimate for the rest of the mission: a rover 2.5 m inside the north edge
ended 18 m off, with the best observed point 0.6 m from it.) Then Bayesian optimisation with the
``bayesian-optimization`` package (UCB, kappa = 1, GP kernel Matern(nu=1.5) + WhiteKernel): fly
to each suggestion, register the last and the best sample of the leg. Estimate: the best observed
point (radius 20 m). Two settings keep a 10-minute mission to tens of CPU seconds: a leg lasts at
least ``min_leg_s`` (10 s: the UAV hovers when the suggestion is where it already is, as a real
waypoint's arrival and the companion computer's GP fit take seconds), and the GP's
hyper-parameters are fitted from one start (``gp_restarts`` 0; the package's default is 5).

Options (strings accepted): ``nyu_early``: ``alt_m`` (30), ``dwell_s`` (5), ``speed_mps`` (8),
``heading_deg`` (270); ``nyu``: ``alt_m`` (50), ``speed_mps`` (9), ``kappa`` (1),
``edge_fraction`` (0.02), ``oob_leg_m`` (100), ``rss_at_0m_db`` (43.4), ``rss_per_m_db``
(0.0919), ``min_leg_s`` (10), ``gp_restarts`` (0).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from search.errors import ConfigError, SafetyViolation
from search.estimators.sampling import (
    Sampler,
    best_row,
    clamp_to_area,
    goto_inside,
    parse_options,
    rect_bounds,
)
from search.strategy import MeasurementRecord, Strategy, check_flight_limits

__all__ = ["RSS_AT_0M_DB", "RSS_PER_M_DB", "NyuEarlyStrategy", "NyuStrategy", "early_step_m"]

# the twin-fitted RSS-to-distance line (73.8 - 20 log10 d, the 2023 twin, fitted over 50-150 m)
RSS_AT_0M_DB = 43.4
RSS_PER_M_DB = 0.0919
ROVER_HEIGHT_M = 1.5
MAX_OOB_M = 150.0
EDGE_M = 3.0   # sweeps and waypoints keep this far inside the fence (a 9 m/s turn overshoots ~2 m)


def early_step_m(k: int, m: int, bound_factor: float = 1.0) -> float:
    """NYU's annealed step with momentum: ``clip(20 exp(-k/5) (10+m)/10 * 40 * bound_factor, 2.5, 100)``."""
    return float(np.clip(20.0 * math.exp(-k / 5.0) * (10 + m) / 10.0 * 40.0 * bound_factor, 2.5, 100.0))


_HEADINGS = {0.0: (0.0, 1.0), 90.0: (1.0, 0.0), 180.0: (0.0, -1.0), 270.0: (-1.0, 0.0)}


class NyuEarlyStrategy(Strategy):
    """NYU's early, annealed hill-climb (see the module docstring)."""

    name = "nyu_early"

    def __init__(self, field, rng: np.random.Generator, **options) -> None:
        super().__init__(field, rng, **options)
        self.o = parse_options("nyu_early", options, {"alt_m": 30.0, "dwell_s": 5.0, "speed_mps": 8.0,
                                                      "heading_deg": 270.0})
        o = self.o
        if o["heading_deg"] % 360.0 not in _HEADINGS:
            raise ConfigError(f"nyu_early strategy: heading_deg={o['heading_deg']:g} must be 0, 90, 180 or 270")
        if not field.min_alt_m <= o["alt_m"] <= field.max_alt_m:
            raise ConfigError(f"nyu_early strategy: alt_m={o['alt_m']} outside {field.min_alt_m:g}-{field.max_alt_m:g} m")
        if not 0 < o["speed_mps"] <= field.max_speed_mps or not o["dwell_s"] > 0:
            raise ConfigError(f"nyu_early strategy: need 0 < speed_mps <= {field.max_speed_mps:g} and dwell_s > 0")
        self.sampler = Sampler()
        self.bounds: dict[float, float] = {}   # heading -> along-axis coordinate past which power fell
        self.steps: list[tuple[int, int, float]] = []   # (k, m, step length) of every step, for inspection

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
        previous = await self._measure(mission)
        best = (previous, drone.position)
        while mission.time_left_s > o["dwell_s"] + 1:
            de, dn = _HEADINGS[heading]
            e, n, _ = drone.enu
            along = e * de + n * dn
            k += 1   # this step counts (the team's code increments before sizing the step)
            m += 1
            step = early_step_m(k, m)
            if heading in self.bounds and along < self.bounds[heading] <= along + step:
                step = early_step_m(k, m, 0.5)   # a boundary lies within the step: be cautious
            self.steps.append((k, m, step))
            te, tn = clamp_to_area(self.field.uav_area, e + step * de, n + step * dn)
            target = self.field.to_coordinate(te, tn, o["alt_m"])
            try:
                await drone.goto_coordinates(target, tolerance=1.0)
            except SafetyViolation:
                pass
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
                                                "rss_at_0m_db": RSS_AT_0M_DB, "rss_per_m_db": RSS_PER_M_DB,
                                                "min_leg_s": 10.0, "gp_restarts": 0.0},
                               integers=("gp_restarts",))
        o = self.o
        check_flight_limits("nyu", field, o["alt_m"], o["speed_mps"])
        if not o["rss_per_m_db"] > 0 or o["min_leg_s"] < 0 or o["oob_leg_m"] <= 0 or o["gp_restarts"] < 0:
            raise ConfigError("nyu strategy: rss_per_m_db and oob_leg_m must be > 0, min_leg_s and gp_restarts >= 0")
        if not 0 <= o["edge_fraction"] <= 1:
            # a fraction of the area's width; a negative one would put the "edge" outside the area
            raise ConfigError(f"nyu strategy: option edge_fraction={o['edge_fraction']:g} must be in [0, 1]")
        self.sampler = Sampler(every_s=0.2)
        self.observed: list[tuple[float, float, float]] = []   # (e, n, power) registered points
        self.oob: tuple[str, float] | None = None               # (edge, rover distance past it) if triggered
        self._fixed: dict[int, float] = {}   # axis (0 east, 1 north) -> coordinate an out-of-bounds leg set

    def on_measurement(self, m: MeasurementRecord) -> None:
        self.sampler.add(m)

    async def _leg(self, drone, mission, e: float, n: float, min_s: float = 0.0) -> list:
        """Fly to (e, n) sampling every 0.2 s; hover so the leg lasts at least *min_s*."""
        self.sampler.open()
        t0 = mission.t_s
        e, n = clamp_to_area(self.field.uav_area, e, n, EDGE_M)
        # the straight leg when the fence allows it, else around a non-convex fence's notch
        await goto_inside(drone, self.field, e, n, self.o["alt_m"], tolerance=1.0)
        left = min_s - (mission.t_s - t0)
        if left > 0:
            await mission.sleep(left)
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
        # 1. south edge east -> west, then west edge south -> north (EDGE_M inside: room to turn)
        m_ = EDGE_M
        first = await self._leg(drone, mission, x1 - m_, y0 + m_)
        self._report_best_so_far(mission, first)
        south = await self._leg(drone, mission, x0 + m_, y0 + m_)
        self._report_best_so_far(mission, first + south)
        west = await self._leg(drone, mission, x0 + m_, y1 - m_)
        bs, bw = best_row(south), best_row(west)
        est_e = bs[0] if bs else 0.5 * (x0 + x1)
        est_n = bw[1] if bw else 0.5 * (y0 + y1)
        self._report(mission, est_e, est_n, 50.0)
        # 2. out-of-bounds check: best point within 2 % of the north or west edge
        legs = [south, west]
        near_north = est_n > y1 - o["edge_fraction"] * (y1 - y0)
        near_west = est_e < x0 + o["edge_fraction"] * (x1 - x0)
        start_e, start_n = est_e, est_n
        if near_north:
            rows = await self._out_of_bounds(drone, mission, (start_e, y1 - EDGE_M), (0.0, -1.0))
            legs.append(rows)
            d = self.rss_distance_past_edge(rows, y1, axis=1)
            if d is not None:
                est_n, self.oob = y1 + d, ("north", d)
                self._fixed[1] = est_n
        if near_west:
            rows = await self._out_of_bounds(drone, mission, (x0 + EDGE_M, start_n), (1.0, 0.0))
            legs.append(rows)
            d = self.rss_distance_past_edge(rows, x0, axis=0)
            if d is not None:
                est_e, self.oob = x0 - d, ("west", d)
                self._fixed[0] = est_e
        self._report(mission, est_e, est_n, 40.0)
        # 3. Bayesian optimisation over the UAV area
        from bayes_opt import BayesianOptimization, acquisition
        from sklearn.gaussian_process.kernels import Matern, WhiteKernel

        self._bounds = {"x": (x0, x1), "y": (y0, y1)}
        opt = BayesianOptimization(f=None, pbounds=self._bounds,
                                   acquisition_function=acquisition.UpperConfidenceBound(kappa=o["kappa"]),
                                   random_state=int(self.rng.integers(2**31)), verbose=0,
                                   allow_duplicate_points=False)
        opt.set_gp_params(kernel=Matern(nu=1.5) + WhiteKernel(), n_restarts_optimizer=int(o["gp_restarts"]))
        for rows in legs:
            self._register(opt, rows)
        while mission.time_left_s > 5:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")   # sklearn's convergence notes on the GP's hyperparameters
                nxt = opt.suggest()
            rows = await self._leg(drone, mission, float(nxt["x"]), float(nxt["y"]), o["min_leg_s"])
            self._register(opt, rows)
            if self.observed:
                k = int(np.argmax([p for _, _, p in self.observed]))
                est_e, est_n, _ = self.observed[k]
                est_e, est_n = self._fixed.get(0, est_e), self._fixed.get(1, est_n)
            self._report(mission, est_e, est_n, 20.0)

    def _report_best_so_far(self, mission, rows) -> None:
        """Before the sweeps end, the best sample so far (a mission shorter than the sweeps,
        ``--max-seconds 90``, had no estimate at all)."""
        b = best_row(rows)
        if b is not None:
            self._report(mission, b[0], b[1], 100.0)

    def _register(self, opt, rows) -> None:
        """Register the last and the best sample of a leg (inside the optimiser's bounds)."""
        from bayes_opt.exception import NotUniqueError

        if not rows:
            return
        best = max(rows, key=lambda r: r[4])
        (bx0, bx1), (by0, by1) = self._bounds["x"], self._bounds["y"]
        for r in (rows[-1], best) if best is not rows[-1] else (best,):
            x, y = min(bx1, max(bx0, r[1])), min(by1, max(by0, r[2]))
            try:
                opt.register(params={"x": x, "y": y}, target=r[4])
            except NotUniqueError:   # hovering in place: the same point again adds nothing new
                continue
            self.observed.append((r[1], r[2], r[4]))

    async def _out_of_bounds(self, drone, mission, start, inward) -> list:
        """Fly from the edge point *start* a leg of ``oob_leg_m`` along *inward*; its samples."""
        await self._leg(drone, mission, *start)
        return await self._leg(drone, mission, start[0] + inward[0] * self.o["oob_leg_m"],
                               start[1] + inward[1] * self.o["oob_leg_m"])

    def rss_distance_past_edge(self, rows, edge: float, axis: int) -> float | None:
        """How far past the edge the rover is, from the twin-fitted RSS-to-distance line.

        Each sample's power gives its 3-D distance to the rover through
        ``power = rss_at_0m_db - rss_per_m_db * distance``; with the altitude that is a horizontal
        distance, minus the sample's distance inside the edge. The median over the leg, or ``None``
        with fewer than 5 samples.
        """
        if len(rows) < 5:
            return None
        a = np.asarray(rows, dtype=np.float64)
        d3 = np.maximum(0.0, (self.o["rss_at_0m_db"] - a[:, 4]) / self.o["rss_per_m_db"])
        horizontal = np.sqrt(np.maximum(0.0, d3 ** 2 - (a[:, 3] - ROVER_HEIGHT_M) ** 2))
        inside = np.abs(a[:, 1 + axis] - edge)
        return float(min(MAX_OOB_M, max(0.0, float(np.median(horizontal - inside)))))
