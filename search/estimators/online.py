"""The estimator a strategy runs in flight: binning, model choice, posterior and its planning aids.

``OnlineEstimator`` bins the ~30.5 Hz measurements into 1-s bins and folds them into one grid
posterior per candidate measurement model. With several candidates (``model="auto"``) it keeps
them all until ``select_after_bins`` bins have been used, then keeps only the one with the
highest marginal likelihood (the environment identifies itself: the twin's clean free-space
channel and the testbed's fading one read very differently).

A bin is folded in with its *last* reading (the binner knows the reading spacing, see
:class:`~search.estimators.binning.Binner`), not when the next bin's first reading arrives: the
estimate reported just before a deadline then holds every reading up to it, the same bins the
batch replay uses (``search.estimators.replay``).

:meth:`OnlineEstimator.information_along` scores a candidate path by the expected information
of measurements along it: with hypotheses drawn from the posterior, each path point gets
``0.5 log(1 + Var[predicted power] / sigma^2)``, the mutual information of a Gaussian channel,
with predictions below the lock threshold clipped there (an unlocked bin says little).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from search.estimators._logsum import logsumexp

from search.errors import ConfigError
from search.estimators.bayes import Estimate, GridPosterior
from search.estimators.binning import Bin, Binner
from search.estimators.model import MeasurementModel, antenna_elevation_deg, load_model

__all__ = ["OnlineEstimator", "AUTO_MODELS"]

AUTO_MODELS = ("testbed2023", "sim-testbed", "sim-twin2023", "sim-free")


class OnlineEstimator:
    """Streaming estimator over the rover area (ENU metres).

    Parameters
    ----------
    area : shapely Polygon
        The rover area.
    model : str or MeasurementModel
        ``"auto"`` (choose among :data:`AUTO_MODELS` by evidence), a shipped model name, a
        TOML path or a model object.
    cell_m : float
        Grid spacing of the posterior.
    select_after_bins : int
        Bins after which only the best model by evidence is kept.
    period_s : float, "auto" or None
        Reading spacing given to the :class:`Binner`: ``"auto"`` (default) learns it from the
        readings, ``None`` closes a bin only at the next bin's first reading (one reading late).
    point_estimate : {"mean", "median"} or None
        The point every model reports (see :meth:`GridPosterior.estimate`); None: each model's own.
    """

    def __init__(self, area, model="auto", cell_m: float = 5.0, select_after_bins: int = 40,
                 period_s: float | str | None = "auto", point_estimate: str | None = None) -> None:
        if isinstance(model, MeasurementModel):
            models = [model]
            names = ["custom"]
        elif model == "auto":
            names = list(AUTO_MODELS)
            models = [load_model(n) for n in names]
        else:
            names = [str(model)]
            models = [load_model(model)]
        if not models:
            raise ConfigError("OnlineEstimator: no model")
        if point_estimate is not None:
            # checked by the model (an unknown name is refused there)
            models = [replace(m, point_estimate=point_estimate) for m in models]
        self.names = names
        self.posteriors = [GridPosterior(m, area, cell_m) for m in models]
        self.select_after_bins = select_after_bins
        self.binner = Binner(models[0].bin_s, models[0].lock_quality_db, period_s=period_s)
        self.bins: list[Bin] = []
        self.chosen: str | None = names[0] if len(names) == 1 else None
        self._evidence: np.ndarray | None = None   # cached until the next bin

    # -- evidence ------------------------------------------------------------------------
    @property
    def posterior(self) -> GridPosterior:
        """The posterior in use (the best by evidence while several are kept)."""
        if len(self.posteriors) == 1:
            return self.posteriors[0]
        if self._evidence is None:
            self._evidence = self.log_evidence()
        return self.posteriors[int(np.argmax(self._evidence))]

    @property
    def model(self) -> MeasurementModel:
        return self.posterior.model

    def log_evidence(self) -> np.ndarray:
        """Untempered log marginal likelihood of each kept model (comparable across models)."""
        out = []
        for p in self.posteriors:
            ll = p.loglik / p.model.tempering
            out.append(float(logsumexp(ll + p.log_prior_level[None, :]) - np.log(len(p.cells))))
        return np.asarray(out)

    def add(self, t_s, east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, power_db, quality_db) -> Bin | None:
        """Add one measurement; return the bin it closed (already folded in), if any.

        After a gap in the readings one measurement can close two bins; both are folded in and
        the later one is returned.
        """
        closed = self.binner.push(t_s, east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, power_db, quality_db)
        for b in closed:
            self.add_bin(b)
        return closed[-1] if closed else None

    def add_bin(self, b: Bin) -> None:
        self.bins.append(b)
        used = [p.update(b) for p in self.posteriors]
        self._evidence = None
        if len(self.posteriors) > 1 and any(used) and self.posteriors[0].n_bins >= self.select_after_bins:
            k = int(np.argmax(self.log_evidence()))
            self.posteriors = [self.posteriors[k]]
            self.names = [self.names[k]]
            self.chosen = self.names[0]

    def estimate(self) -> Estimate:
        return self.posterior.estimate()

    # -- planning aids -------------------------------------------------------------------
    def sample_hypotheses(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """*n* (cell E/N, level) draws from the joint posterior."""
        p = self.posterior
        lj = p.loglik + p.log_prior_level[None, :]
        lj = lj - logsumexp(lj)
        w = np.exp(lj.ravel())
        idx = rng.choice(w.size, size=n, p=w / w.sum())
        ci, li = np.unravel_index(idx, lj.shape)
        return p.cells[ci], p.levels[li]

    def predicted_db(self, points: np.ndarray, cells: np.ndarray, levels: np.ndarray) -> np.ndarray:
        """Predicted power (points x hypotheses), level flight (no tilt) at each point (E, N, U)."""
        m = self.model
        de = cells[None, :, 0] - points[:, None, 0]
        dn = cells[None, :, 1] - points[:, None, 1]
        du = m.rover_height_m - points[:, None, 2] + np.zeros_like(de)
        dist = np.sqrt(de * de + dn * dn + du * du)
        el = antenna_elevation_deg(de, dn, du)
        return m.base_db(dist, el) + levels[None, :]

    def information_along(self, points: np.ndarray, cells: np.ndarray, levels: np.ndarray) -> np.ndarray:
        """Expected information (nats) of one bin at each point (see the module docstring)."""
        m = self.model
        pred = np.maximum(self.predicted_db(points, cells, levels), m.lock_mid_db)
        var = pred.var(axis=1)
        sigma2 = 0.5 * (m.sigma_below_db ** 2 + m.sigma_above_db ** 2)
        return 0.5 * np.log1p(var / sigma2)
