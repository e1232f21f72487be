"""Cramer-Rao bound on the rover position for a flown trajectory under the measurement model.

The unknowns are the rover's (east, north) and the transmit level (a nuisance). Each usable
1-s bin contributes the Fisher information of its power reading:

``J += w * tempering * k_t / sigma^2 * g g^T``, with ``g = d mu / d(east, north, level)``,

where ``mu`` is the predicted power (:meth:`MeasurementModel.base_db` plus the level),
``w`` the bin's lock weight, ``k_t = (nu + 1) / (nu + 3)`` the Student-t's Fisher factor and
``sigma^2 = s_lo * s_hi`` the product of the two half-scales (``sigma_below_db``,
``sigma_above_db``), times the square of the model's elevation noise profile
(:meth:`MeasurementModel.noise_scale`) at the bin's antenna elevation, as in the estimator's
:meth:`MeasurementModel.locked_loglik`. ``k_t / (s_lo * s_hi)`` is the exact Fisher information
for the location of the two-piece Student-t (:func:`~search.estimators.model.two_piece_t_logpdf`):
the half with scale ``s`` carries ``k_t / (s * (s_lo + s_hi))``, and the two halves sum to it
(for equal scales, the Student-t's ``k_t / s^2``; before, ``crb.py`` used the mean of the squared
scales, which for unequal scales underestimates the information: the ``testbed2023`` model's
bound read 1.38 x too large). The level's Gaussian prior
(``level_sd_db``) adds ``1 / level_sd_db^2`` to its own entry. The tempering (the model's allowance for
correlated bins) makes this the bound the estimator's own likelihood implies; with
``tempering=1`` it is the bound for independent bins. Unlocked bins are left out (they carry
little information), so the bound is slightly optimistic where the lock edge was informative.
The geometry is the estimator's (:meth:`GridPosterior.geometry`): with ``use_attitude`` the
antenna elevation, and the body-frame bearing for the azimuth term when ``has_azimuth``. The
per-bin scale is taken at the true rover (its own dependence on the position is ignored).

The returned figure is the RMS horizontal bound ``sqrt(trace(J^-1)[east, north])`` in metres.
"""

from __future__ import annotations

import math

import numpy as np

from search.estimators.binning import Bin
from search.estimators.model import MeasurementModel, antenna_direction_deg, antenna_elevation_deg

__all__ = ["position_fisher", "crb_rms_m"]


def _geometry(model: MeasurementModel, rover_e: float, rover_n: float, be, bn, bu, roll, pitch, yaw):
    """Distance, antenna elevation and (or None) body-frame bearing, as the estimator computes them."""
    de, dn = rover_e - be, rover_n - bn
    du = model.rover_height_m - bu
    dist = np.sqrt(de * de + dn * dn + du * du)
    az = None
    if model.use_attitude and model.has_azimuth:
        pairs = [antenna_direction_deg(np.array([a]), np.array([b]), np.array([c]), r, p, y)
                 for a, b, c, r, p, y in zip(de, dn, du, roll, pitch, yaw)]
        el = np.array([e1[0] for e1, _ in pairs], dtype=np.float64)
        az = np.array([a1[0] for _, a1 in pairs], dtype=np.float64)
    elif model.use_attitude:
        el = np.array([antenna_elevation_deg(np.array([a]), np.array([b]), np.array([c]), r, p, y)[0]
                       for a, b, c, r, p, y in zip(de, dn, du, roll, pitch, yaw)], dtype=np.float64)
    else:
        el = np.degrees(np.arctan2(-du, np.hypot(de, dn)))
    return dist, el, az


def _predicted(model: MeasurementModel, rover_e: float, rover_n: float, be, bn, bu, roll, pitch, yaw):
    dist, el, az = _geometry(model, rover_e, rover_n, be, bn, bu, roll, pitch, yaw)
    return model.base_db(dist, el, az)


def position_fisher(bins: list[Bin], model: MeasurementModel, rover_east_m: float, rover_north_m: float,
                    *, step_m: float = 0.25, tempered: bool = True) -> np.ndarray:
    """The 3x3 Fisher information on (east, north, level) of *bins* at the true rover."""
    use = [b for b in bins if b.n > 0 and b.up_m >= model.min_alt_m and b.n_locked > 0
           and b.locked_fraction >= model.min_locked_fraction and math.isfinite(b.power_db)]
    if not use:
        j = np.zeros((3, 3))
        j[2, 2] = 1.0 / model.level_sd_db ** 2
        return j
    cols = np.array([(b.east_m, b.north_m, b.up_m, b.roll_deg, b.pitch_deg, b.yaw_deg) for b in use]).T
    w = np.array([min(1.0, b.n_locked / model.full_weight_locked) for b in use])
    f = lambda e, n: _predicted(model, e, n, *cols)  # noqa: E731
    ge = (f(rover_east_m + step_m, rover_north_m) - f(rover_east_m - step_m, rover_north_m)) / (2 * step_m)
    gn = (f(rover_east_m, rover_north_m + step_m) - f(rover_east_m, rover_north_m - step_m)) / (2 * step_m)
    g = np.column_stack([ge, gn, np.ones_like(ge)])
    nu = model.nu
    _, el, _ = _geometry(model, rover_east_m, rover_north_m, *cols)
    k = model.noise_scale(el)   # the estimator's per-bin factor on both residual scales
    # the two-piece t's location information is k_t / (s_lo * s_hi): s^2 for equal scales
    sigma2 = (model.sigma_below_db * model.sigma_above_db) * k * k
    scale = (nu + 1) / (nu + 3) * (model.tempering if tempered else 1.0)
    j = scale * (g * (w / sigma2)[:, None]).T @ g
    j[2, 2] += 1.0 / model.level_sd_db ** 2   # the level prior the estimator uses (a Bayesian bound on it)
    return j


def crb_rms_m(bins: list[Bin], model: MeasurementModel, rover_east_m: float, rover_north_m: float,
              *, tempered: bool = True) -> float:
    """RMS horizontal position bound (m); ``inf`` when the trajectory cannot locate the rover."""
    j = position_fisher(bins, model, rover_east_m, rover_north_m, tempered=tempered)
    try:
        cov = np.linalg.inv(j)
    except np.linalg.LinAlgError:
        return math.inf
    v = cov[0, 0] + cov[1, 1]
    if not np.isfinite(v) or v <= 0 or np.linalg.cond(j) > 1e12:
        return math.inf
    return float(math.sqrt(v))
