"""Fit the measurement model on recorded flights whose rover position is known.

Steps (all on 1-s bins above ``min_alt_m``):

1. gain profile + per-flight transmit level + two-piece Student-t scales + (optionally) the
   elevation profile of the log noise scale, by maximum likelihood on the locked bins
   (distance exponent fixed: with these trajectories it is not identifiable against an
   elevation profile), with second-difference smoothness penalties on both profiles and a
   ridge pulling the noise profile to 0 where the data are thin; optionally (``excess_knots_m``)
   an excess loss piecewise-linear in the distance, 0 at the first knot, fitted jointly;
2. the lock logistic ``P(locked | predicted power)`` on all bins; optionally (``offlock``) the
   median power of the unlocked bins' readings against the predicted power (power sum of a
   floor and a linear term, Student-t residual), kept only where it explains the readings
   better than a constant by ``OFFLOCK_MIN_GAIN`` nats per bin (else ``offlock_weight`` = 0);
3. the level prior: mean and spread of the per-flight levels, over the flights with at least
   ``LEVEL_MIN_LOCKED_BINS`` usable locked bins (a flight with none at all is refused: its
   level would be only the starting guess);
4. the tempering factor: the posterior is evaluated on every flight at checkpoints and the
   factor is chosen so that the 90 % regions hold the truth in ~90 % of the cases (with
   leave-one-flight-out models when ``calibrate_lofo`` is set).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize

from search.errors import InputError
from search.estimators.binning import Bin, bin_samples
from search.estimators.geo import flight_enu
from search.estimators.model import MeasurementModel, antenna_direction_deg, two_piece_t_logpdf
from search.flightlogs import FlightLog

__all__ = ["FlightBins", "prepare_flight", "prepare_arrays", "fit_model", "calibrate_tempering", "CHECKPOINTS_S"]

CHECKPOINTS_S = (60.0, 120.0, 180.0, 240.0, 300.0, 360.0, 420.0, 480.0, 540.0, 600.0)


@dataclass
class FlightBins:
    """A flight's bins with the geometry to its true rover (ENU metres)."""

    name: str
    bins: list[Bin]
    rover_east_m: float
    rover_north_m: float
    distance_m: np.ndarray
    elevation_deg: np.ndarray
    locked: np.ndarray
    power_db: np.ndarray
    weight: np.ndarray
    valid: np.ndarray
    azimuth_deg: np.ndarray | None = None   # body-frame bearing of the rover (deg)
    power_unlocked_db: np.ndarray | None = None   # median power of each bin's unlocked readings


def prepare_flight(log: FlightLog, frame, model: MeasurementModel) -> FlightBins:
    """Bin a flight and compute distance and antenna elevation of each bin to the true rover."""
    if not log.has_truth:
        raise InputError(f"flight {log.name}: fitting needs the true rover position (sidecar)")
    e, n, u = flight_enu(frame, log.lat_deg, log.lon_deg, log.alt_m)
    re_, rn_, _ = frame.to_enu(log.rover_lat_deg, log.rover_lon_deg, 0.0)
    return prepare_arrays(log.name, log.t_s, e, n, u, log.roll_deg, log.pitch_deg, log.yaw_deg,
                          log.power_db, log.quality_db, float(re_), float(rn_), model)


def prepare_arrays(name, t_s, east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, power_db, quality_db,
                   rover_east_m: float, rover_north_m: float, model: MeasurementModel) -> FlightBins:
    """:func:`prepare_flight` for a series already in the field's ENU frame."""
    bins = bin_samples(t_s, east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, power_db,
                       quality_db, bin_s=model.bin_s, lock_quality_db=model.lock_quality_db)
    re_, rn_ = rover_east_m, rover_north_m
    k = len(bins)
    dist, el, az = np.zeros(k), np.zeros(k), np.zeros(k)
    locked, power, weight, valid = np.zeros(k, bool), np.full(k, np.nan), np.zeros(k), np.zeros(k, bool)
    power_unl = np.array([b.power_unlocked_db for b in bins], dtype=np.float64)
    for i, b in enumerate(bins):
        de, dn, du = re_ - b.east_m, rn_ - b.north_m, model.rover_height_m - b.up_m
        dist[i] = float(np.sqrt(de * de + dn * dn + du * du))
        if model.use_attitude:
            e1, a1 = antenna_direction_deg(np.array([de]), np.array([dn]), np.array([du]),
                                           b.roll_deg, b.pitch_deg, b.yaw_deg)
            el[i], az[i] = float(e1[0]), float(a1[0])
        else:
            el[i] = float(np.degrees(np.arctan2(-du, np.hypot(de, dn))))
            az[i] = float(np.degrees(np.arctan2(de, dn)))
        valid[i] = b.n > 0 and b.up_m >= model.min_alt_m
        locked[i] = b.n_locked > 0 and b.locked_fraction >= model.min_locked_fraction and np.isfinite(b.power_db)
        power[i] = b.power_db
        weight[i] = min(1.0, b.n_locked / model.full_weight_locked)
    return FlightBins(name, bins, re_, rn_, dist, el, locked, power, weight, valid, az, power_unl)


LEVEL_MIN_LOCKED_BINS = 10   # usable locked bins a flight needs for its level to enter the level prior
NOISE_RIDGE = 1.0   # ridge on the log noise scale per knot (0 = the base scales)
EXCESS_RIDGE = 0.01   # ridge (per dB^2) on the distance excess loss per knot
AZIMUTH_RIDGE = 0.1   # ridge (per dB^2) on the azimuth harmonic per knot, where the bearings are thin


def _fit_gain_and_noise(flights: list[FlightBins], model: MeasurementModel, smooth: float,
                        noise_smooth: float | None = None, azimuth_smooth: float | None = None,
                        azimuth_min_deg: float = -90.0, excess_knots_m: list[float] | None = None,
                        excess_smooth: float = 1.0):
    knots = np.asarray(model.knots_deg)
    nk, nf = len(knots), len(flights)
    anchor = int(np.argmin(np.abs(knots - 40.0)))   # gain(40 deg) = 0: the level absorbs the rest
    free = [j for j in range(nk) if j != anchor]
    data = []
    for f, fb in enumerate(flights):
        m = fb.valid & fb.locked
        az = fb.azimuth_deg if fb.azimuth_deg is not None else np.zeros_like(fb.elevation_deg)
        data.append((f, fb.elevation_deg[m], fb.power_db[m] + 10 * model.path_loss_exponent *
                     np.log10(np.maximum(fb.distance_m[m], 1.0)), fb.weight[m], az[m], fb.distance_m[m]))
    if sum(len(d[1]) for d in data) < 30:
        raise InputError("fit: fewer than 30 usable locked bins")
    f_idx = np.concatenate([np.full(len(d[1]), d[0]) for d in data])
    el = np.concatenate([d[1] for d in data])
    y = np.concatenate([d[2] for d in data])
    w = np.concatenate([d[3] for d in data])
    a_rad = np.radians(np.concatenate([d[4] for d in data]))
    dist = np.concatenate([d[5] for d in data])
    # interpolation matrix of the gain profile at each bin's elevation
    eye = np.eye(nk)
    basis = np.stack([np.interp(el, knots, eye[j]) for j in range(nk)], axis=1)
    nu = model.nu

    nh = nk - 1 if noise_smooth is not None else 0   # the noise profile is 0 at the anchor too
    # cos and sin harmonic per knot at or above azimuth_min_deg (0 below: there each flight sees
    # the rover from one bearing, and a bearing term would only trade with the flight's level)
    az_knots = np.flatnonzero(knots >= azimuth_min_deg) if azimuth_smooth is not None else np.zeros(0, int)
    na = len(az_knots)
    cos_b = basis[:, az_knots] * np.cos(a_rad)[:, None]
    sin_b = basis[:, az_knots] * np.sin(a_rad)[:, None]
    # excess loss (dB) on distance knots, 0 at the first knot (and nearer), flat beyond the last
    dk = np.asarray(excess_knots_m if excess_knots_m is not None else [], dtype=np.float64)
    ne = max(len(dk) - 1, 0)
    ex_basis = (np.stack([np.interp(dist, dk, np.eye(len(dk))[j]) for j in range(1, len(dk))], axis=1)
                if ne else np.zeros((len(dist), 0)))

    def unpack(theta):
        levels = theta[:nf]
        g = np.zeros(nk)
        g[free] = theta[nf:nf + nk - 1]
        h = np.zeros(nk)
        if nh:
            h[free] = theta[nf + nk - 1:nf + nk - 1 + nh]
        o = nf + nk - 1 + nh
        ac, as_ = np.zeros(nk), np.zeros(nk)
        ac[az_knots], as_[az_knots] = theta[o:o + na], theta[o + na:o + 2 * na]
        ex = np.concatenate([[0.0], theta[o + 2 * na:o + 2 * na + ne]]) if ne else np.zeros(0)
        s_lo, s_hi = np.exp(theta[-2:])
        return levels, g, h, s_lo, s_hi, ac, as_, ex

    def objective(theta):
        levels, g, h, s_lo, s_hi, ac, as_, ex = unpack(theta)
        r = y - levels[f_idx] - basis @ g
        if ne:
            r = r + ex_basis @ ex[1:]
        if na:
            r = r - cos_b @ ac[az_knots] - sin_b @ as_[az_knots]
        k = np.exp(basis @ h)
        nll = -np.sum(w * two_piece_t_logpdf(r, s_lo * k, s_hi * k, nu))
        pen = smooth * np.sum(np.diff(g, 2) ** 2)
        if nh:
            pen += noise_smooth * np.sum(np.diff(h, 2) ** 2) + NOISE_RIDGE * np.sum(h * h)
        if na:
            pen += azimuth_smooth * (np.sum(np.diff(ac, 2) ** 2) + np.sum(np.diff(as_, 2) ** 2))
            pen += AZIMUTH_RIDGE * (np.sum(ac * ac) + np.sum(as_ * as_))
        if ne:
            pen += excess_smooth * np.sum(np.diff(ex, 2) ** 2) + EXCESS_RIDGE * np.sum(ex * ex)
        return nll + pen

    lv0 = np.array([np.median(y[f_idx == f]) if np.any(f_idx == f) else np.median(y) for f in range(nf)])
    theta0 = np.concatenate([lv0, np.zeros(nk - 1), np.zeros(nh), np.zeros(2 * na), np.zeros(ne),
                             np.log([8.0, 4.0])])
    res = minimize(objective, theta0, method="L-BFGS-B", options={"maxiter": 3000})
    levels, g, h, s_lo, s_hi, ac, as_, ex = unpack(res.x)
    return levels, g, float(s_lo), float(s_hi), h, ac, as_, ex


def _fit_lock(flights: list[FlightBins], model: MeasurementModel, levels: np.ndarray
              ) -> tuple[float, float]:
    preds, ys = [], []
    for fb, lv in zip(flights, levels):
        m = fb.valid
        az = None if fb.azimuth_deg is None else fb.azimuth_deg[m]
        preds.append(lv + model.base_db(fb.distance_m[m], fb.elevation_deg[m], az))
        ys.append(fb.locked[m])
    x, y = np.concatenate(preds), np.concatenate(ys)

    def nll(theta):
        mid, logw = theta
        p = 1 / (1 + np.exp(-np.clip((x - mid) / np.exp(logw), -50, 50)))
        p = model.lock_floor + (1 - 2 * model.lock_floor) * p
        return -np.sum(np.where(y, np.log(p), np.log1p(-p)))

    res = minimize(nll, [float(np.median(x)), np.log(3.0)], method="Nelder-Mead")
    return float(res.x[0]), float(np.exp(res.x[1]))


OFFLOCK_MIN_GAIN = 0.02   # nats per unlocked bin the off-lock model must gain over a constant
OFFLOCK_MIN_BINS = 50
OFFLOCK_WEIGHT = 1.0   # weight of the term where fitted (unlocked bins come in long correlated runs)
OFFLOCK_FLOOR_PCT = 1.0   # the floor: this percentile of the unlocked medians (not identifiable)


def _fit_offlock(flights: list[FlightBins], model: MeasurementModel, levels: np.ndarray) -> dict:
    """Off-lock power model on the unlocked bins at the training levels; ``{}`` when uninformative."""
    preds, ys = [], []
    for fb, lv in zip(flights, levels):
        if fb.power_unlocked_db is None:
            continue
        m = fb.valid & ~fb.locked & np.isfinite(fb.power_unlocked_db)
        az = None if fb.azimuth_deg is None else fb.azimuth_deg[m]
        preds.append(lv + model.base_db(fb.distance_m[m], fb.elevation_deg[m], az))
        ys.append(fb.power_unlocked_db[m])
    if not preds:
        return {}
    x, y = np.concatenate(preds), np.concatenate(ys)
    if len(x) < OFFLOCK_MIN_BINS:
        return {}
    nu = model.nu
    floor = float(np.percentile(y, OFFLOCK_FLOOR_PCT))

    def nll_null(theta):
        return -np.sum(two_piece_t_logpdf(y - theta[0], np.exp(theta[1]), np.exp(theta[1]), nu))

    def nll(theta):
        a, b, ls = theta
        mm = replace(model, offlock_floor_db=floor, offlock_intercept_db=a, offlock_slope=b,
                     offlock_sigma_db=float(np.exp(ls)))
        return -np.sum(mm.offlock_loglik(y, x))

    r0 = minimize(nll_null, [float(np.median(y)), np.log(5.0)], method="Nelder-Mead")
    r1 = minimize(nll, [float(np.median(y)), 0.0, float(r0.x[1])], method="Nelder-Mead",
                  options={"maxiter": 4000, "xatol": 1e-4, "fatol": 1e-4})
    a, b, ls = (float(v) for v in r1.x)
    gain = (r0.fun - r1.fun) / len(y)
    if b <= 0 or gain < OFFLOCK_MIN_GAIN:
        return {}
    return {"offlock_weight": OFFLOCK_WEIGHT, "offlock_floor_db": floor, "offlock_intercept_db": a,
            "offlock_slope": b, "offlock_sigma_db": float(np.exp(ls))}


def fit_model(flights: list[FlightBins], base: MeasurementModel | None = None, *, smooth: float = 20.0,
              noise_smooth: float | None = None, azimuth_smooth: float | None = None,
              azimuth_min_deg: float = -90.0, offlock: bool = False, excess_knots_m: list[float] | None = None,
              excess_smooth: float = 1.0, source: str = "") -> MeasurementModel:
    """Fit gain, noise, lock and level prior on *flights* (tempering left as in *base*).

    With *noise_smooth* the residual scale gets an elevation profile (``noise_log_scale``)
    with that smoothness penalty; without it the scales are the same at every elevation.
    With *azimuth_smooth* the gain gets a first harmonic of the body-frame bearing per
    elevation knot (``azimuth_cos_db``, ``azimuth_sin_db``), smoothed across knots, on the
    knots at or above *azimuth_min_deg* (0 below). With *offlock* the unlocked bins' power
    model is fitted too (:func:`_fit_offlock`); without it, or where it finds no signal, it
    stays off (``offlock_weight`` = 0).
    """
    base = base or MeasurementModel()
    if not flights:
        raise InputError("fit: no flights")
    n_locked = [int(np.count_nonzero(fb.valid & fb.locked)) for fb in flights]
    for fb, n in zip(flights, n_locked):
        if n == 0:
            raise InputError(f"fit: flight {fb.name} has no usable locked bins (its level cannot be fitted)")
    prior = np.array([n >= LEVEL_MIN_LOCKED_BINS for n in n_locked])
    if not prior.any():
        raise InputError(f"fit: no flight has {LEVEL_MIN_LOCKED_BINS} usable locked bins for the level prior")
    levels, g, s_lo, s_hi, h, ac, as_, ex = _fit_gain_and_noise(flights, base, smooth, noise_smooth, azimuth_smooth,
                                                           azimuth_min_deg, excess_knots_m, excess_smooth)
    model = replace(base, gain_db=[float(v) for v in g], sigma_below_db=s_lo, sigma_above_db=s_hi,
                    noise_log_scale=[float(v) for v in h], azimuth_cos_db=[float(v) for v in ac],
                    azimuth_sin_db=[float(v) for v in as_],
                    excess_knots_m=[float(v) for v in excess_knots_m] if excess_knots_m else None,
                    excess_loss_db=[float(v) for v in ex] if excess_knots_m else None)
    mid, width = _fit_lock(flights, model, levels)
    prior_levels = levels[prior]   # levels fitted on too few bins stay out of the prior
    sd = float(np.std(prior_levels)) if len(prior_levels) > 1 else base.level_sd_db
    off = {"offlock_weight": 0.0}
    if offlock:
        off.update(_fit_offlock(flights, model, levels))
    return replace(model, **off, lock_mid_db=mid, lock_width_db=width, level_mean_db=float(np.mean(prior_levels)),
                   level_sd_db=max(2.0, sd), source=source or base.source)


def checkpoint_logliks(fb: FlightBins, model: MeasurementModel, area, checkpoints=CHECKPOINTS_S,
                       cell_m: float = 4.0):
    """Untempered cumulative log-likelihoods of the grid at each checkpoint (for calibration)."""
    from search.estimators.bayes import GridPosterior

    post = GridPosterior(replace(model, tempering=1.0), area, cell_m)
    out = []
    t0 = 0.0
    cps = list(checkpoints)
    j = 0
    for b in fb.bins:
        while j < len(cps) and b.t_s > t0 + cps[j]:
            out.append(post.loglik.copy())
            j += 1
        post.update(b)
    while j < len(cps):
        out.append(post.loglik.copy())
        j += 1
    return post, out


def coverage_for(post, logliks, truth_en, tempering: float, prob: float = 0.9):
    """Fraction of checkpoints whose ``prob`` radius holds the truth, and the mean error."""
    hits, errs = [], []
    for ll in logliks:
        post.loglik = tempering * ll
        est = post.estimate(prob)
        err = float(np.hypot(est.east_m - truth_en[0], est.north_m - truth_en[1]))
        hits.append(err <= est.radius90_m)
        errs.append(err)
    return float(np.mean(hits)), float(np.mean(errs))


def calibrate_tempering(items, candidates=(1.0, 0.7, 0.5, 0.35, 0.25, 0.18, 0.12, 0.08, 0.05),
                        prob: float = 0.9) -> tuple[float, dict[float, float]]:
    """Pick the largest tempering whose pooled coverage is >= *prob*.

    *items* is a list of ``(post, logliks, truth_en)`` from :func:`checkpoint_logliks`.
    """
    cov: dict[float, float] = {}
    for t in candidates:
        c = [coverage_for(p, ll, tr, t, prob)[0] for p, ll, tr in items]
        cov[t] = float(np.mean(c))
    ok = [t for t in candidates if cov[t] >= prob]
    best = max(ok) if ok else min(candidates)
    return best, cov
