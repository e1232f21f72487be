"""Rover-position estimators fed with 1-s bins of sounder measurements.

``bayes`` (the default, foxhunt's) is a grid posterior over the whole rover area with a
measurement model learned from real flights (:mod:`search.estimators.model`); ``maxpower``
(the strongest bin's position, what NYU and the AERPAW sample reported) and ``centroid`` (a
power-weighted centroid of the strongest bins) are simple references.

All estimators share one interface: ``update(bin) -> bool`` and ``estimate() -> Estimate``.
"""

from __future__ import annotations

import numpy as np

from search.errors import ConfigError
from search.estimators.bayes import Estimate, GridPosterior
from search.estimators.binning import Bin, Binner, bin_samples
from search.estimators.model import DEFAULT_MODEL, MeasurementModel, load_model

__all__ = [
    "Bin",
    "Binner",
    "bin_samples",
    "Estimate",
    "GridPosterior",
    "MeasurementModel",
    "load_model",
    "DEFAULT_MODEL",
    "ESTIMATORS",
    "make_estimator",
    "MaxPowerEstimator",
    "CentroidEstimator",
]


class MaxPowerEstimator:
    """The position of the strongest locked bin (projected into the rover area)."""

    def __init__(self, area, min_alt_m: float = 5.0, min_locked_fraction: float = 0.3) -> None:
        self.area = area
        self.min_alt_m = min_alt_m
        self.min_locked_fraction = min_locked_fraction
        self.best: Bin | None = None
        self.n_bins = 0

    def update(self, b: Bin) -> bool:
        if b.up_m < self.min_alt_m or b.locked_fraction < self.min_locked_fraction or not np.isfinite(b.power_db):
            return False
        self.n_bins += 1
        if self.best is None or b.power_db > self.best.power_db:
            self.best = b
        return True

    def estimate(self) -> Estimate:
        if self.best is None:
            c = self.area.centroid
            return Estimate(float(c.x), float(c.y), float(np.sqrt(self.area.area)), 0)
        return Estimate(self.best.east_m, self.best.north_m, float("nan"), self.n_bins)


class CentroidEstimator(MaxPowerEstimator):
    """Linear-power-weighted centroid of the 10 % strongest locked bins."""

    def __init__(self, area, min_alt_m: float = 5.0, min_locked_fraction: float = 0.3,
                 top_fraction: float = 0.1) -> None:
        super().__init__(area, min_alt_m, min_locked_fraction)
        self.top_fraction = top_fraction
        self.rows: list[tuple[float, float, float]] = []

    def update(self, b: Bin) -> bool:
        if not super().update(b):
            return False
        self.rows.append((b.east_m, b.north_m, b.power_db))
        return True

    def estimate(self) -> Estimate:
        if not self.rows:
            return super().estimate()
        a = np.asarray(self.rows)
        k = max(1, int(np.ceil(self.top_fraction * len(a))))
        top = a[np.argsort(a[:, 2])[-k:]]
        w = 10 ** ((top[:, 2] - top[:, 2].max()) / 10)
        e, n = (w @ top[:, :2]) / w.sum()
        return Estimate(float(e), float(n), float("nan"), self.n_bins)


ESTIMATORS = ("bayes", "maxpower", "centroid")


def make_estimator(name: str, area, model: MeasurementModel | None = None, cell_m: float = 4.0):
    """Build an estimator by name over the rover *area* (ENU shapely polygon)."""
    if name == "bayes":
        return GridPosterior(model or load_model(), area, cell_m)
    model = model or load_model()
    if name == "maxpower":
        return MaxPowerEstimator(area, model.min_alt_m, model.min_locked_fraction)
    if name == "centroid":
        return CentroidEstimator(area, model.min_alt_m, model.min_locked_fraction)
    raise ConfigError(f"unknown estimator {name!r} (choose from {', '.join(ESTIMATORS)})")
