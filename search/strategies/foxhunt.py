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
``cell_m`` (5), ``hypotheses`` (150), ``altitudes`` ("25,40,60,90"), ``legs_m`` ("40,80,140").
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from search.errors import ConfigError, SafetyViolation
from search.estimators.online import OnlineEstimator
from search.strategy import MeasurementRecord, PosteriorMap, Strategy

__all__ = ["FoxhuntStrategy"]

_DEFAULTS = {"model": "auto", "alt_m": "40", "speed_mps": "9.5", "cell_m": "5", "hypotheses": "150",
             "altitudes": "25,40,60,90", "legs_m": "40,80,140"}


def _floats(text: str, key: str) -> list[float]:
    try:
        vals = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError as exc:
        raise ConfigError(f"foxhunt strategy: option {key}={text!r} is not a comma-separated list of numbers") from exc
    if not vals:
        raise ConfigError(f"foxhunt strategy: option {key} is empty")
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
        try:
            self.alt_m = float(o["alt_m"])
            self.speed_mps = float(o["speed_mps"])
            self.cell_m = float(o["cell_m"])
            self.n_hyp = int(o["hypotheses"])
        except ValueError as exc:
            raise ConfigError(f"foxhunt strategy: bad numeric option ({exc})") from exc
        if not field.min_alt_m <= self.alt_m <= field.max_alt_m:
            raise ConfigError(f"foxhunt strategy: alt_m={self.alt_m} outside {field.min_alt_m:g}-{field.max_alt_m:g} m")
        if not 0 < self.speed_mps <= field.max_speed_mps:
            raise ConfigError(f"foxhunt strategy: speed_mps={self.speed_mps} outside (0, {field.max_speed_mps:g}]")
        if self.n_hyp < 10:
            raise ConfigError("foxhunt strategy: hypotheses must be >= 10")
        lo, hi = field.min_alt_m + 1.0, field.max_alt_m - 1.0
        self.altitudes = [min(hi, max(lo, a)) for a in _floats(o["altitudes"], "altitudes")]
        self.legs_m = [x for x in _floats(o["legs_m"], "legs_m") if x > 0]
        self.estimator = OnlineEstimator(field.rover_area, o["model"], self.cell_m)
        self.inner = field.uav_area.buffer(-3.0)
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
    def _candidates(self, e: float, n: float) -> list[tuple[float, float, float]]:
        out = []
        for k in range(16):
            a = 2 * math.pi * (k + self.rng.uniform(-0.3, 0.3)) / 16
            for leg in self.legs_m:
                te, tn = e + leg * math.sin(a), n + leg * math.cos(a)
                if not self.inner.covers(shapely.Point(te, tn)):
                    continue
                for alt in self.altitudes:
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
                # outside the inner area (should not happen): head back to its centre
                c = self.inner.centroid
                leg = (float(c.x), float(c.y), self.alt_m)
            target = self.field.to_coordinate(*leg)
            self.legs.append((mission.t_s, *leg))
            try:
                await drone.goto_coordinates(target, tolerance=3.0)
            except SafetyViolation:
                await mission.sleep(1.0)
