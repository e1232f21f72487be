"""The UGA team's 2023 strategy: a Gaussian-process radio map steered by Bayesian optimisation.

Reproduced from the challenge paper's description of the team's method:

* **Samples.** The UAV hovers ``hover_s`` (about 6 s) at each waypoint and averages the power
  (dB) and position of the measurements; a sample is dropped as a receiver "dropout" when the
  variance of the quality readings over the hover exceeds a threshold (``quality_var_db2``, set
  from testbed data). The first sample is taken right after take-off, facing north-west; until one
  sample has been accepted the threshold doubles after each rejection (the team's "exponentially
  increase the threshold until it accepted this first sample").
* **Radio map.** A scikit-learn ``GaussianProcessRegressor`` with kernel
  ``C * RBF + WhiteKernel`` (hyper-parameters fitted to the accepted samples) maps power over two
  grids: the UAV area (guidance) and the rover area (estimation).
* **Waypoints.** Three scripted waypoints spread over the UAV area establish the path-loss
  direction; then each next waypoint is the UCB maximiser ``mean + kappa * std`` over the
  UAV-area grid, approached by at most ``step_m`` (30 m) per waypoint.
* **Estimate.** ``argmax(mean - 2 std)`` over the rover-area grid, reported after every accepted
  sample; its 90 % radius is the 90th percentile distance of the grid cells whose lower bound is
  within ``radius_db`` of the best one. Once, when the estimates have settled (after
  ``settle_after_s``, 180 s of the mission, the last ``settle_n`` (5) estimates within
  ``settle_m`` (20 m) of their centre), the UAV flies the final circle of ``circle_n`` (18)
  waypoints of radius ``circle_r_m`` (50 m) around the estimate (those inside the fence),
  sampling at each, then carries on with UCB. These settling rules are the team's code's
  (SunLab-UGA's AFAR script: settling is counted after the 3-minute mark, on five estimates
  within 20 m, and the circle is flown once). Before, 3 estimates within 10 m from the second
  sample on started a circle at 113-183 s, around the cell next to a scripted waypoint (with 2-4
  samples, ``mean - 2 std`` peaks beside the strongest one), and a new one whenever the estimate
  moved 10 m: 3-4 UCB legs were left in a 10-minute mission.

Options (strings accepted): ``alt_m`` (40), ``speed_mps`` (8), ``hover_s`` (6),
``quality_var_db2`` (4), ``kappa`` (2), ``step_m`` (30), ``guide_grid_m`` (10),
``rover_grid_m`` (5), ``length_scale_m`` (60), ``circle_r_m`` (50), ``circle_n`` (18),
``settle_m`` (20), ``settle_n`` (5), ``settle_after_s`` (180), ``radius_db`` (2).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import shapely
from shapely.geometry import Point

from search.errors import ConfigError
from search.estimators.sampling import Sampler, clamp_to_area, goto_inside, parse_options
from search.strategy import MeasurementRecord, PosteriorMap, Strategy, check_flight_limits

__all__ = ["HoverSample", "UgaStrategy", "area_grid", "lcb_estimate", "make_gp"]

_DEFAULTS = {"alt_m": 40.0, "speed_mps": 8.0, "hover_s": 6.0, "quality_var_db2": 4.0, "kappa": 2.0,
             "step_m": 30.0, "guide_grid_m": 10.0, "rover_grid_m": 5.0, "length_scale_m": 60.0,
             "circle_r_m": 50.0, "circle_n": 18.0, "settle_m": 20.0, "settle_n": 5.0, "settle_after_s": 180.0,
             "radius_db": 2.0}
_SCRIPTED = ((0.5, 0.5), (0.15, 0.85), (0.15, 0.15))   # fractions of the UAV area's box, after the first sample
_MAX_FIRST_TRIES = 12


class HoverSample:
    """One hover's averaged sample: position, mean power, quality variance, accepted or not."""

    __slots__ = ("accepted", "east_m", "north_m", "power_db", "quality_var_db2", "t_s")

    def __init__(self, t_s: float, east_m: float, north_m: float, power_db: float, quality_var_db2: float,
                 accepted: bool) -> None:
        self.t_s, self.east_m, self.north_m = t_s, east_m, north_m
        self.power_db, self.quality_var_db2, self.accepted = power_db, quality_var_db2, accepted


def area_grid(area, step_m: float) -> np.ndarray:
    """Centres of a *step_m* grid covering *area* (shapely polygon), shape ``(n, 2)`` east/north."""
    x0, y0, x1, y1 = area.bounds
    xs = np.arange(x0 + 0.5 * step_m, x1, step_m)
    ys = np.arange(y0 + 0.5 * step_m, y1, step_m)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    inside = shapely.contains_xy(area, pts[:, 0], pts[:, 1])
    return pts[inside]


def make_gp(length_scale_m: float, random_state: int):
    """The team's GP: ``C * RBF + WhiteKernel`` on normalised power, hyper-parameters fitted."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * RBF(length_scale_m, (5.0, 1000.0))
              + WhiteKernel(0.1, (1e-5, 1e1)))
    return GaussianProcessRegressor(kernel=kernel, normalize_y=True, n_restarts_optimizer=2,
                                    random_state=random_state)


def lcb_estimate(mean: np.ndarray, std: np.ndarray, grid: np.ndarray, radius_db: float,
                 floor_m: float) -> tuple[float, float, float]:
    """``argmax(mean - 2 std)`` over *grid* and a 90 % radius: ``(east_m, north_m, radius90_m)``."""
    lcb = mean - 2.0 * std
    k = int(np.argmax(lcb))
    near = grid[lcb >= lcb[k] - radius_db]
    dist = np.hypot(near[:, 0] - grid[k, 0], near[:, 1] - grid[k, 1])
    return float(grid[k, 0]), float(grid[k, 1]), float(max(floor_m, np.percentile(dist, 90)))


class UgaStrategy(Strategy):
    """UGA's GP radio map with UCB guidance (see the module docstring)."""

    name = "uga"

    def __init__(self, field, rng: np.random.Generator, **options) -> None:
        super().__init__(field, rng, **options)
        o = parse_options("uga", options, _DEFAULTS, integers=("circle_n", "settle_n"))
        check_flight_limits("uga", field, o["alt_m"], o["speed_mps"])
        for key in ("hover_s", "quality_var_db2", "step_m", "guide_grid_m", "rover_grid_m", "length_scale_m",
                    "circle_r_m", "settle_m"):
            if not o[key] > 0:
                raise ConfigError(f"uga strategy: {key} must be > 0")
        if o["circle_n"] < 3 or o["settle_n"] < 2 or o["kappa"] < 0 or o["radius_db"] < 0 or o["settle_after_s"] < 0:
            raise ConfigError("uga strategy: need circle_n >= 3, settle_n >= 2, kappa >= 0, radius_db >= 0, "
                              "settle_after_s >= 0")
        self.o = o
        self.inner = field.uav_area.buffer(-3.0)
        shapely.prepare(self.inner)
        self.guide_grid = area_grid(self.inner, o["guide_grid_m"])
        self.rover_grid = area_grid(field.rover_area, o["rover_grid_m"])
        if len(self.guide_grid) == 0 or len(self.rover_grid) == 0:
            raise ConfigError("uga strategy: a grid step leaves no grid point in the UAV or rover area")
        self.gp_seed = int(rng.integers(2**31 - 1))
        self.threshold_db2 = o["quality_var_db2"]
        self.sampler = Sampler()
        self.samples: list[HoverSample] = []
        self.estimates: list[tuple[float, float]] = []
        self.circles: list[tuple[float, float]] = []
        self._gp = None

    # -- sampling -----------------------------------------------------------------------
    def on_measurement(self, m: MeasurementRecord) -> None:
        self.sampler.add(m)

    @property
    def accepted(self) -> list[HoverSample]:
        return [s for s in self.samples if s.accepted]

    async def _hover_sample(self, mission) -> HoverSample | None:
        """Hover ``hover_s``, average, apply the quality-variance go/no-go filter."""
        self.sampler.open()
        await mission.sleep(self.o["hover_s"])
        rows = self.sampler.close()
        if not rows:
            return None
        a = np.asarray(rows, dtype=np.float64)
        qvar = float(np.var(a[:, 5]))
        s = HoverSample(float(a[-1, 0]), float(a[:, 1].mean()), float(a[:, 2].mean()), float(a[:, 4].mean()),
                        qvar, qvar <= self.threshold_db2)
        if not s.accepted and not self.accepted:
            self.threshold_db2 *= 2.0   # nothing accepted yet: relax the go/no-go threshold
        self.samples.append(s)
        return s

    async def _goto(self, drone, e: float, n: float) -> None:
        e, n = clamp_to_area(self.field.uav_area, e, n, 3.0)
        # the straight leg when the fence allows it, else around a non-convex fence's notch
        await goto_inside(drone, self.field, e, n, self.o["alt_m"], tolerance=1.0)

    # -- the radio map ------------------------------------------------------------------
    def _fit(self) -> None:
        from sklearn.exceptions import ConvergenceWarning

        acc = self.accepted
        x = np.array([[s.east_m, s.north_m] for s in acc])
        y = np.array([s.power_db for s in acc])
        gp = make_gp(self.o["length_scale_m"], self.gp_seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)   # a hyper-parameter at its bound
            gp.fit(x, y)
        self._gp = gp

    def _predict(self, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean, std = self._gp.predict(grid, return_std=True)
        return np.asarray(mean, dtype=np.float64), np.asarray(std, dtype=np.float64)

    def _estimate(self, mission) -> None:
        acc = self.accepted
        if not acc:
            return
        if len(acc) < 2:
            e, n, r = acc[0].east_m, acc[0].north_m, 150.0
        else:
            self._fit()
            mean, std = self._predict(self.rover_grid)
            e, n, r = lcb_estimate(mean, std, self.rover_grid, self.o["radius_db"], self.o["rover_grid_m"])
        e, n = clamp_to_area(self.field.rover_area, e, n, 0.0)
        self.estimates.append((e, n))
        c = self.field.to_coordinate(e, n, 0.0)
        mission.report_estimate(c.lat, c.lon, r)

    def _ucb_target(self, e: float, n: float) -> tuple[float, float]:
        mean, std = self._predict(self.guide_grid)
        k = int(np.argmax(mean + self.o["kappa"] * std))
        te, tn = self.guide_grid[k]
        d = math.hypot(te - e, tn - n)
        if d > self.o["step_m"]:
            te, tn = e + (te - e) * self.o["step_m"] / d, n + (tn - n) * self.o["step_m"] / d
        return float(te), float(tn)

    def _settled(self, t_s: float) -> tuple[float, float] | None:
        """The centre of the final circle, once: after ``settle_after_s``, when the last
        ``settle_n`` estimates lie within ``settle_m`` of their centre; else None."""
        k = int(self.o["settle_n"])
        if self.circles or t_s < self.o["settle_after_s"] or len(self.accepted) < 2 or len(self.estimates) < k:
            return None
        last = np.asarray(self.estimates[-k:])
        centre = last.mean(axis=0)
        if np.max(np.hypot(last[:, 0] - centre[0], last[:, 1] - centre[1])) > self.o["settle_m"]:
            return None
        return float(centre[0]), float(centre[1])

    def posterior_map(self) -> PosteriorMap | None:
        if self._gp is None:
            return None
        step = self.o["rover_grid_m"]
        x0, y0, x1, y1 = self.field.rover_area.bounds
        xs, ys = np.arange(x0 + 0.5 * step, x1, step), np.arange(y0 + 0.5 * step, y1, step)
        gx, gy = np.meshgrid(xs, ys)
        mean, _ = self._predict(np.column_stack([gx.ravel(), gy.ravel()]))
        return PosteriorMap(xs, ys, mean.reshape(gy.shape), "GP mean power (dB)")

    # -- the flight ---------------------------------------------------------------------
    async def _sample_at(self, drone, mission, e: float, n: float) -> None:
        await self._goto(drone, e, n)
        s = await self._hover_sample(mission)
        if s is not None and s.accepted:
            self._estimate(mission)

    async def run(self, drone, mission) -> None:
        o = self.o
        await drone.takeoff(o["alt_m"])
        await drone.set_groundspeed(o["speed_mps"])
        await drone.set_heading(315.0)
        # the first sample: relax the go/no-go threshold until one is accepted
        for _ in range(_MAX_FIRST_TRIES):
            s = await self._hover_sample(mission)
            if s is not None and s.accepted:
                break
        self._estimate(mission)
        x0, y0, x1, y1 = self.inner.bounds
        for fx, fy in _SCRIPTED:
            if mission.time_left_s < o["hover_s"] + 2:
                return
            await self._sample_at(drone, mission, x0 + fx * (x1 - x0), y0 + fy * (y1 - y0))
        while mission.time_left_s > o["hover_s"] + 2:
            centre = self._settled(mission.t_s) if self._gp is not None else None
            if centre is not None:
                self.circles.append(centre)
                await self._circle(drone, mission, centre)
                continue
            e, n, _ = drone.enu
            if self._gp is None:   # fewer than two accepted samples: keep to the script's centre
                te, tn = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            else:
                te, tn = self._ucb_target(e, n)
            await self._sample_at(drone, mission, te, tn)

    async def _circle(self, drone, mission, centre: tuple[float, float]) -> None:
        o = self.o
        n_pts = int(o["circle_n"])
        for k in range(n_pts):
            if mission.time_left_s < o["hover_s"] + 2:
                return
            a = 2.0 * math.pi * k / n_pts
            pe, pn = centre[0] + o["circle_r_m"] * math.sin(a), centre[1] + o["circle_r_m"] * math.cos(a)
            if not self.inner.covers(Point(pe, pn)):
                continue
            await self._sample_at(drone, mission, pe, pn)
