"""A grid posterior over the rover position, the transmit level marginalised.

The prior is uniform over the whole rover area (no hiding spot, no past rover position is
used). Each 1-s :class:`~search.estimators.binning.Bin` multiplies the posterior by the
measurement model's likelihood on a (cell x level) grid; the estimate is the posterior mean,
which is far more robust than the most likely cell on fading channels, and its uncertainty is
the radius around it holding 90 % of the posterior mass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import shapely.ops
from search.estimators._logsum import logsumexp

from search.errors import ConfigError
from search.estimators.binning import Bin
from search.estimators.model import MeasurementModel, antenna_direction_deg, antenna_elevation_deg

__all__ = ["Estimate", "GridPosterior", "grid_cells", "spatial_median"]

#: spatial_median stops when an iteration moves the point less than this (m)
MEDIAN_TOL_M = 1e-3
MEDIAN_MAX_ITER = 500


@dataclass(frozen=True)
class Estimate:
    """A position estimate in ENU metres with its 90 % radius."""

    east_m: float
    north_m: float
    radius90_m: float
    n_bins: int = 0


def grid_cells(area, cell_m: float) -> np.ndarray:
    """Centres (E, N) of a square grid of ``cell_m`` covering a shapely polygon (centres inside)."""
    # NaN fails every comparison and inf leaves no cell: test for what is allowed
    if not (np.isfinite(cell_m) and cell_m > 0):
        raise ConfigError(f"cell_m must be a finite number > 0 (got {cell_m})")
    x0, y0, x1, y1 = area.bounds
    xs = np.arange(x0 + cell_m / 2, x1, cell_m)
    ys = np.arange(y0 + cell_m / 2, y1, cell_m)
    gx, gy = np.meshgrid(xs, ys)
    gx, gy = gx.ravel(), gy.ravel()
    inside = shapely.contains_xy(area, gx, gy)
    cells = np.column_stack([gx[inside], gy[inside]])
    if len(cells) == 0:
        raise ConfigError("grid_cells: the area holds no grid cell")
    return cells


def spatial_median(points: np.ndarray, weights: np.ndarray, tol_m: float = MEDIAN_TOL_M,
                   max_iter: int = MEDIAN_MAX_ITER) -> np.ndarray:
    """The weighted spatial (geometric) median of *points*: the point minimising
    ``sum(w * |x - points|)``.

    Weiszfeld's iteration from the weighted mean, with Vardi and Zhang's step when the iterate
    lands on a point (there plain Weiszfeld divides by zero; their step moves off it unless it
    is the median). Points of zero weight are ignored.

    Parameters
    ----------
    points : (n, 2) array
    weights : (n,) array of weights >= 0, not all 0
    """
    pts = np.asarray(points, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or w.shape != (len(pts),):
        raise ConfigError(f"spatial_median: need (n, 2) points and n weights (got {pts.shape}, {w.shape})")
    if not (np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() > 0):
        raise ConfigError("spatial_median: weights must be finite, >= 0 and not all 0")
    nz = w > 0
    pts, w = pts[nz], w[nz] / w.sum()
    x = w @ pts
    for _ in range(max_iter):
        d = np.hypot(pts[:, 0] - x[0], pts[:, 1] - x[1])
        at = d <= 1e-12
        inv = np.where(at, 0.0, w / np.where(at, 1.0, d))
        t = inv @ pts / inv.sum() if inv.sum() > 0 else x
        eta = float(w[at].sum())
        if eta > 0:   # the iterate sits on a point of weight eta (Vardi-Zhang)
            r = np.hypot(*(inv @ (pts - x)))
            if r <= eta:   # that point is the median
                return x
            t = (1 - eta / r) * t + min(1.0, eta / r) * x
        if np.hypot(*(t - x)) < tol_m:
            return t
        x = t
    return x


class GridPosterior:
    """Posterior over (rover cell, transmit level) updated bin by bin.

    Parameters
    ----------
    model : MeasurementModel
    area : shapely Polygon
        The rover area in ENU metres (the prior's support).
    cell_m : float
        Grid spacing.
    """

    def __init__(self, model: MeasurementModel, area, cell_m: float = 4.0) -> None:
        self.model = model
        self.area = area
        self.cells = grid_cells(area, cell_m)
        self.cell_m = cell_m
        self.levels = model.level_grid()
        self.log_prior_level = model.level_log_prior(self.levels)
        self.loglik = np.zeros((len(self.cells), len(self.levels)))
        self.n_bins = 0
        self._visited: list[tuple[float, float, float]] = []

    # -- evidence ------------------------------------------------------------------------
    def geometry(self, east_m: float, north_m: float, up_m: float, roll_deg: float = 0.0,
                 pitch_deg: float = 0.0, yaw_deg: float = 0.0,
                 cells: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Distance (m), antenna elevation and body-frame azimuth (deg; None when the model has
        no azimuth term) of every cell (or the given cells) from one UAV pose."""
        m = self.model
        c = self.cells if cells is None else cells
        de = c[:, 0] - east_m
        dn = c[:, 1] - north_m
        du = np.full(len(c), m.rover_height_m - up_m)
        dist = np.sqrt(de * de + dn * dn + du * du)
        az = None
        if m.use_attitude and m.has_azimuth:
            el, az = antenna_direction_deg(de, dn, du, roll_deg, pitch_deg, yaw_deg)
        elif m.use_attitude:
            el = antenna_elevation_deg(de, dn, du, roll_deg, pitch_deg, yaw_deg)
        else:
            el = np.degrees(np.arctan2(-du, np.hypot(de, dn)))
        return dist, el, az

    def predicted_base_db(self, east_m: float, north_m: float, up_m: float, roll_deg: float = 0.0,
                          pitch_deg: float = 0.0, yaw_deg: float = 0.0,
                          cells: np.ndarray | None = None) -> np.ndarray:
        """Predicted power minus level for every cell (or the given cells) from one UAV pose."""
        dist, el, az = self.geometry(east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, cells)
        return self.model.base_db(dist, el, az)

    def bin_loglik(self, b: Bin) -> np.ndarray | None:
        """The (cell x level) log-likelihood of one bin, tempered; None if the bin is unusable."""
        m = self.model
        if b.n == 0 or b.up_m < m.min_alt_m:
            return None
        dist, el, az = self.geometry(b.east_m, b.north_m, b.up_m, b.roll_deg, b.pitch_deg, b.yaw_deg)
        pred = m.base_db(dist, el, az)[:, None] + self.levels[None, :]
        locked = b.n_locked > 0 and b.locked_fraction >= m.min_locked_fraction and np.isfinite(b.power_db)
        if locked:
            w = min(1.0, b.n_locked / m.full_weight_locked)
            ll = w * m.locked_loglik(b.power_db - pred, el[:, None]) + m.lock_logprob(pred, True)
        else:
            ll = m.lock_logprob(pred, False)
            if m.has_offlock and np.isfinite(b.power_unlocked_db):
                ll = ll + m.offlock_weight * m.offlock_loglik(b.power_unlocked_db, pred)
        return m.tempering * ll

    def novelty_weight(self, b: Bin) -> float:
        """Down-weight a bin taken where many bins were already taken (correlated shadowing)."""
        m = self.model
        if m.novelty_radius_m <= 0 or not self._visited:
            return 1.0
        v = np.asarray(self._visited)
        d2 = (v[:, 0] - b.east_m) ** 2 + (v[:, 1] - b.north_m) ** 2 + (v[:, 2] - b.up_m) ** 2
        k = int(np.count_nonzero(d2 < m.novelty_radius_m ** 2))
        return 1.0 / (1.0 + k / m.novelty_count)

    def update(self, b: Bin) -> bool:
        """Fold one bin into the posterior; return whether it was used."""
        ll = self.bin_loglik(b)
        if ll is None:
            return False
        w = self.novelty_weight(b)
        self._visited.append((b.east_m, b.north_m, b.up_m))
        self.loglik += w * ll
        self.n_bins += 1
        return True

    # -- summaries -----------------------------------------------------------------------
    def cell_log_posterior(self) -> np.ndarray:
        """Log posterior of each cell (level marginalised), normalised."""
        lp = logsumexp(self.loglik + self.log_prior_level[None, :], axis=1)
        return lp - logsumexp(lp)

    def cell_posterior(self) -> np.ndarray:
        """Posterior probability of each cell."""
        return np.exp(self.cell_log_posterior())

    def level_posterior(self) -> np.ndarray:
        """Posterior of the transmit level (cells marginalised)."""
        lp = logsumexp(self.loglik, axis=0) + self.log_prior_level
        return np.exp(lp - logsumexp(lp))

    def estimate(self, prob: float = 0.9) -> Estimate:
        """Point estimate and the radius around it holding ``prob`` of the posterior mass.

        The point is the posterior mean (``model.point_estimate = "mean"``) or the posterior's
        spatial median (``"median"``, :func:`spatial_median`). With ``model.mean_mass`` < 1
        either is taken over the most probable cells holding that share of the mass only (far,
        thin tails of the posterior do not pull it). A point outside a non-convex rover area is
        moved to the area's nearest point.
        """
        p = self.cell_posterior()
        if self.model.point_estimate == "median":
            keep, w = self._core(p, self.model.mean_mass)
            point = spatial_median(self.cells[keep], w)
        else:
            point = self._core_mean(p, self.model.mean_mass)
        mean = self._inside(point)
        r = np.hypot(self.cells[:, 0] - mean[0], self.cells[:, 1] - mean[1])
        order = np.argsort(r)
        cum = np.cumsum(p[order])
        k = min(int(np.searchsorted(cum, prob)), len(r) - 1)
        radius = float(r[order][k]) + self.cell_m / 2
        return Estimate(float(mean[0]), float(mean[1]), radius, self.n_bins)

    def _inside(self, mean: np.ndarray) -> np.ndarray:
        """*mean*, or where it lies outside the rover area (a non-convex one: an L-shaped area's
        mean can fall in the notch) the area's nearest point to it, which minimises the expected
        squared error among the points of the area (that error is ``|a - mean|^2`` plus a
        constant). A convex area always holds its cells' mean, so it is left as it is."""
        if shapely.contains_xy(self.area, float(mean[0]), float(mean[1])):
            return mean
        near = shapely.ops.nearest_points(self.area, shapely.Point(float(mean[0]), float(mean[1])))[0]
        return np.array([near.x, near.y])

    def _core_mean(self, p: np.ndarray, mass: float) -> np.ndarray:
        """Mean over the highest-probability cells holding *mass* of *p* (all cells at 1)."""
        if mass >= 1.0:
            return p @ self.cells
        keep, w = self._core(p, mass)
        return w @ self.cells[keep] / w.sum()

    @staticmethod
    def _core(p: np.ndarray, mass: float) -> tuple[np.ndarray | slice, np.ndarray]:
        """Index (an array, or every cell's slice at *mass* 1: no copy of the cells) and
        probabilities of the highest-probability cells holding *mass* of *p*."""
        if mass >= 1.0:
            return slice(None), p
        order = np.argsort(p)[::-1]
        k = min(int(np.searchsorted(np.cumsum(p[order]), mass)) + 1, len(p))
        keep = np.flatnonzero(p >= p[order[k - 1]])   # every cell tied at the cutoff (argsort's order is arbitrary)
        return keep, p[keep]

    def map_cell(self) -> tuple[float, float]:
        """The most probable cell (for comparison only; the mean is the robust estimate)."""
        k = int(np.argmax(self.cell_log_posterior()))
        return float(self.cells[k, 0]), float(self.cells[k, 1])
