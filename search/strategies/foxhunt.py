"""foxhunt's own strategy: a robust Bayesian posterior and information-driven legs.

Estimation (:class:`~search.estimators.online.OnlineEstimator`): 1-s bins of the sounder's
measurements update a grid posterior over the *whole* rover area (uniform prior: no hiding
spot or past rover position is used) with a measurement model learned from real flights or
from the profile (``model=auto`` picks by evidence), the transmit level marginalised, a
two-piece Student-t likelihood and quality/lock-aware weights. Every closed bin reports the
posterior mean with its 90 % radius.

Planning: at the end of each leg, candidate legs (16 headings x 3 lengths x 4 altitudes,
inside the geofence) are scored by the expected information of the bins along them, per
second of flight (see :meth:`OnlineEstimator.information_along`), against hypotheses drawn
from the posterior; the best is flown at the speed limit. Altitude is chosen like heading:
the elevation gain peaks at 30-45 degrees and the overhead null makes hovering above the
rover uninformative, which the information score sees.

Options: ``model`` (auto), ``alt_m`` (take-off altitude, 40), ``speed_mps`` (9.5),
``cell_m`` (5), ``hypotheses`` (150), ``altitudes`` ("25,40,60,90"), ``legs_m`` ("40,80,140"),
and for a rover far beyond the fence (see :meth:`FoxhuntStrategy.outside_mode`)
``outside_elevation_deg`` (40; 0: the fixed ``outside_altitudes``), ``outside_altitudes`` ("90"),
``outside_mass`` (0.5), ``outside_depth_m`` (25), ``outside_margin_m`` (6),
``outside_min_sigma_db`` (2), and ``point_estimate`` (the point reported: ``model``, the model's
own, by default; ``mean`` or ``median``, see :meth:`GridPosterior.estimate
<search.estimators.bayes.GridPosterior.estimate>`).
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from search.errors import ConfigError, SafetyViolation
from search.estimators.model import POINT_ESTIMATES
from search.estimators.online import OnlineEstimator
from search.strategy import MeasurementRecord, PosteriorMap, Strategy, check_flight_limits

__all__ = ["FoxhuntStrategy"]

TURN_CLEARANCE_M = 10.0  # a leg end within this of the fence is flown to a stop (leg ends sit 3-6 m inside)
SETTLE_SPEED_MPS = 0.5

_DEFAULTS = {"model": "auto", "alt_m": "40", "speed_mps": "9.5", "cell_m": "5", "hypotheses": "150",
             "altitudes": "25,40,60,90", "legs_m": "40,80,140", "outside_altitudes": "90",
             "outside_mass": "0.5", "outside_margin_m": "6",
             "outside_depth_m": "25", "outside_min_sigma_db": "2", "outside_elevation_deg": "40",
             "point_estimate": "model"}


def _floats(text: str, key: str) -> list[float]:
    try:
        vals = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError as exc:
        raise ConfigError(f"foxhunt strategy: option {key}={text!r} is not a comma-separated list of numbers") from exc
    if not vals:
        raise ConfigError(f"foxhunt strategy: option {key} is empty")
    if not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"foxhunt strategy: option {key}={text!r} has a non-finite entry")
    return vals


class FoxhuntStrategy(Strategy):
    """foxhunt's strategy (see the module docstring)."""

    name = "foxhunt"

    def __init__(self, field, rng: np.random.Generator, **options) -> None:
        super().__init__(field, rng, **options)
        unknown = set(options) - set(_DEFAULTS)
        if unknown:
            raise ConfigError(f"foxhunt strategy: unknown option(s) {', '.join(sorted(unknown))} "
                              f"(known: {', '.join(_DEFAULTS)})")
        o = {**_DEFAULTS, **{k: str(v) for k, v in options.items()}}

        def number(key: str, kind=float):
            """Option *key* as a number, or a ConfigError naming it (``alt_m=`` had said only
            "could not convert string to float")."""
            try:
                return kind(o[key])
            except ValueError:
                raise ConfigError(f"foxhunt strategy: option {key}={o[key]!r} is not a "
                                  f"{'whole number' if kind is int else 'number'}") from None

        self.alt_m = number("alt_m")
        self.speed_mps = number("speed_mps")
        self.cell_m = number("cell_m")
        self.n_hyp = number("hypotheses", int)
        self.outside_mass = number("outside_mass")
        outside_margin_m = number("outside_margin_m")
        self.outside_depth_m = number("outside_depth_m")
        self.outside_min_sigma_db = number("outside_min_sigma_db")
        self.outside_elevation_deg = number("outside_elevation_deg")
        # nan/inf pass (or crash) the range checks below: refuse them by name
        for key in ("alt_m", "speed_mps", "cell_m", "outside_mass", "outside_margin_m", "outside_depth_m",
                    "outside_min_sigma_db", "outside_elevation_deg"):
            if not math.isfinite(float(o[key])):
                raise ConfigError(f"foxhunt strategy: option {key}={o[key]!r} is not a finite number")
        check_flight_limits("foxhunt", field, self.alt_m, self.speed_mps)
        if self.n_hyp < 10:
            raise ConfigError("foxhunt strategy: hypotheses must be >= 10")
        if not 0 <= self.outside_elevation_deg < 90:
            raise ConfigError(f"foxhunt strategy: outside_elevation_deg={self.outside_elevation_deg} must be in "
                              "[0, 90) (0: the fixed outside_altitudes)")
        if not 0 < self.outside_mass <= 1 or self.outside_depth_m < 0 or outside_margin_m < 0:
            raise ConfigError(f"foxhunt strategy: outside_mass={self.outside_mass} must be in (0, 1], "
                              f"outside_depth_m={self.outside_depth_m} and outside_margin_m={outside_margin_m} >= 0")
        # a metre inside the band, or its middle when the band is under 2 m wide (a fixed metre
        # put every leg below the floor of a 20-20.5 m band)
        margin = min(1.0, (field.max_alt_m - field.min_alt_m) / 2.0)
        lo, hi = field.min_alt_m + margin, field.max_alt_m - margin
        self._alt_limits = (lo, hi)
        self.altitudes = [min(hi, max(lo, a)) for a in _floats(o["altitudes"], "altitudes")]
        self.outside_altitudes = [min(hi, max(lo, a)) for a in _floats(o["outside_altitudes"], "outside_altitudes")]
        self.legs_m = [x for x in _floats(o["legs_m"], "legs_m") if x > 0]
        if not self.legs_m:
            # an empty list would leave the planner no candidate leg
            raise ConfigError(f"foxhunt strategy: option legs_m={o['legs_m']!r} has no positive leg length")
        if o["point_estimate"] not in ("model", *POINT_ESTIMATES):
            raise ConfigError(f"foxhunt strategy: option point_estimate={o['point_estimate']!r} must be one of "
                              f"model, {', '.join(POINT_ESTIMATES)}")
        self.estimator = OnlineEstimator(field.rover_area, o["model"], self.cell_m,
                                         point_estimate=None if o["point_estimate"] == "model" else o["point_estimate"])
        # cells of the posterior grid more than outside_depth_m beyond the fence
        cells = self.estimator.posterior.cells
        depth = shapely.distance(field.uav_area, shapely.points(cells))
        self._outside_cells = depth > self.outside_depth_m
        self.inner = field.uav_area.buffer(-3.0)
        # high legs end further inside: the vehicle overshoots more after a long climb
        self.inner_outside = field.uav_area.buffer(-max(3.0, outside_margin_m))
        # a leg's straight path must stay in the fence too: on a non-convex UAV area a leg end
        # inside it can lie across a notch (on a convex one this never drops a candidate)
        self._fence = field.uav_area
        # where a turn at a leg's end stays inside the fence (see _settle_near_fence)
        self._turn_area = field.uav_area.buffer(-TURN_CLEARANCE_M)
        shapely.prepare(self._turn_area)
        self._convex_fence = bool(self._fence.equals(self._fence.convex_hull))
        # the leg end when no candidate leg fits (a field too small for the shortest leg)
        c = self.inner.centroid
        self._home_point = (float(c.x), float(c.y)) if self.inner.covers(c) else tuple(
            float(v) for v in self.inner.representative_point().coords[0])
        self.outside_legs = 0   # legs planned for a posterior beyond the fence
        self._mission = None
        self.legs: list[tuple[float, float, float, float]] = []   # (t, e, n, alt) of each chosen leg end

    # -- estimation ----------------------------------------------------------------------
    def on_measurement(self, m: MeasurementRecord) -> None:
        b = self.estimator.add(m.t_s, m.east_m, m.north_m, m.up_m, m.roll_deg, m.pitch_deg, m.yaw_deg,
                               m.power_db, m.quality_db)
        if b is not None and self._mission is not None and self.estimator.posterior.n_bins > 0:
            self._report()

    def _report(self) -> None:
        est = self.estimator.estimate()
        c = self.field.to_coordinate(est.east_m, est.north_m, 0.0)
        self._mission.report_estimate(c.lat, c.lon, est.radius90_m)

    def posterior_map(self) -> PosteriorMap | None:
        p = self.estimator.posterior
        cells, prob = p.cells, p.cell_posterior()
        xs, ys = np.unique(cells[:, 0]), np.unique(cells[:, 1])
        grid = np.full((len(ys), len(xs)), np.nan)
        grid[np.searchsorted(ys, cells[:, 1]), np.searchsorted(xs, cells[:, 0])] = prob
        return PosteriorMap(xs, ys, grid, "posterior")

    # -- planning ------------------------------------------------------------------------
    def outside_probability(self) -> float:
        """Posterior probability that the rover is more than ``outside_depth_m`` beyond the fence."""
        return float(self.estimator.posterior.cell_posterior()[self._outside_cells].sum())

    def outside_mode(self) -> bool:
        """Whether the next leg is planned for a rover far beyond the fence.

        True when the posterior puts more than ``outside_mass`` (0.5) on cells more than
        ``outside_depth_m`` (25 m) beyond the UAV area (a rover that close to the fence is still
        seen at useful elevations from low legs; the 24 m west strip never triggers it) and the
        model in use is a fading one: its mean residual scale is at least
        ``outside_min_sigma_db`` (2 dB). On a clean channel (the twin's 0.5 dB models) low
        readings are trustworthy and the information score's own altitudes do better.
        Then legs end ``outside_margin_m`` (6 m) inside the fence, at the altitude from which the
        posterior mean of that mass is seen ``outside_elevation_deg`` (40) above the horizon, within
        the flight limits (with ``outside_elevation_deg=0``: at the fixed ``outside_altitudes``, 90 m).

        A rover far beyond the fence is seen at low elevation from a low UAV, where the elevation
        gain is steep and least certain and the range along the fence normal is confounded
        with the transmit level; from high up the elevation changes with that range through
        the well-known part of the gain profile (measured: see README.md ("Missions on random rovers")).
        """
        m = self.estimator.model
        if 0.5 * (m.sigma_below_db + m.sigma_above_db) < self.outside_min_sigma_db:
            return False
        return self.outside_probability() > self.outside_mass

    def outside_target(self) -> tuple[float, float]:
        """Posterior mean (E, N) of the cells more than ``outside_depth_m`` beyond the fence."""
        p = self.estimator.posterior
        w = p.cell_posterior()[self._outside_cells]
        c = p.cells[self._outside_cells]
        t = (w @ c) / max(float(w.sum()), 1e-12)
        return float(t[0]), float(t[1])

    def _outside_altitudes(self, te: float, tn: float, target: tuple[float, float] | None) -> list[float]:
        """Leg-end altitudes in outside mode: the one that sees *target* at ``outside_elevation_deg``
        from (te, tn), within the flight limits, or the fixed ``outside_altitudes``."""
        if target is None:
            return self.outside_altitudes
        lo, hi = self._alt_limits
        h = math.hypot(target[0] - te, target[1] - tn)
        return [min(hi, max(lo, h * math.tan(math.radians(self.outside_elevation_deg))))]

    def _candidates(self, e: float, n: float) -> list[tuple[float, float, float]]:
        out = []
        outside = self.outside_mode()
        inner = self.inner_outside if outside else self.inner
        self.outside_legs += int(outside)
        # altitude by depth: the elevation gain peaks at 30-45 degrees, so a leg towards a rover
        # 100 m beyond the fence ends high and one towards a rover 30 m beyond ends low
        target = self.outside_target() if outside and self.outside_elevation_deg > 0 else None
        for k in range(16):
            a = 2 * math.pi * (k + self.rng.uniform(-0.3, 0.3)) / 16
            for leg in self.legs_m:
                te, tn = e + leg * math.sin(a), n + leg * math.cos(a)
                if not inner.covers(shapely.Point(te, tn)):
                    continue
                if not self._convex_fence and not self._fence.covers(shapely.LineString([(e, n), (te, tn)])):
                    continue
                for alt in (self._outside_altitudes(te, tn, target) if outside else self.altitudes):
                    out.append((te, tn, alt))
        return out

    def plan_leg(self, e: float, n: float, u: float) -> tuple[float, float, float] | None:
        """The next leg end (E, N, alt) by expected information per second, or None."""
        cands = self._candidates(e, n)
        if not cands:
            return None
        cells, levels = self.estimator.sample_hypotheses(self.n_hyp, self.rng)
        best, best_score = None, -math.inf
        for te, tn, alt in cands:
            horiz = math.hypot(te - e, tn - n)
            k = max(2, int(horiz / self.speed_mps))
            s = np.linspace(1.0 / k, 1.0, k)
            pts = np.column_stack([e + s * (te - e), n + s * (tn - n), u + np.minimum(1.0, 2 * s) * (alt - u)])
            info = float(self.estimator.information_along(pts, cells, levels).sum())
            duration = horiz / self.speed_mps + abs(alt - u) / 3.0 + 2.0
            score = info / duration
            if score > best_score:
                best, best_score = (te, tn, alt), score
        return best

    async def run(self, drone, mission) -> None:
        self._mission = mission
        await drone.takeoff(self.alt_m)
        await drone.set_groundspeed(self.speed_mps)
        while mission.time_left_s > 2.0:
            e, n, u = drone.enu
            leg = self.plan_leg(e, n, u)
            if leg is None:
                # no leg fits (outside the inner area, or a field too small for the shortest
                # leg): head for a point inside it, or wait a second when already there (a goto
                # to where the UAV is returns at once and the loop spun without time passing)
                he, hn = self._home_point
                if math.hypot(he - e, hn - n) < 3.0:
                    await mission.sleep(1.0)
                    continue
                leg = (he, hn, self.alt_m)
            target = self.field.to_coordinate(*leg)
            self.legs.append((mission.t_s, *leg))
            try:
                await drone.goto_coordinates(target, tolerance=3.0)
            except SafetyViolation:
                await mission.sleep(1.0)
            await self._settle_near_fence(drone, mission)

    async def _settle_near_fence(self, drone, mission) -> None:
        """Near the fence, let the UAV stop at its leg end before the next leg is planned.

        A leg ends 3 m short of its end point, still moving at the approach speed (~3 m/s);
        the next leg's straight path is checked against the fence, but the vehicle turns into
        it on a curve that carries it on along its old heading (measured: 5.6 m on from 2.7
        m/s, which took one mission 1 m past the north fence). Within ``TURN_CLEARANCE_M`` of
        the fence the strategy waits, in 0.2-s steps, until the UAV is under
        ``SETTLE_SPEED_MPS``.
        """
        while mission.time_left_s > 2.0:
            e, n, _ = drone.enu
            v = drone.velocity
            if math.hypot(v.north, v.east) < SETTLE_SPEED_MPS or shapely.contains_xy(self._turn_area, e, n):
                return
            await mission.sleep(0.2)
