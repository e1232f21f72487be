"""Review fixes: the CRB uses the estimator's noise profile and azimuth term; the level prior
uses only flights whose level was fitted on locked bins."""

from dataclasses import replace

import numpy as np
import pytest

from search.errors import InputError
from search.estimators.binning import Bin
from search.estimators.crb import crb_rms_m
from search.estimators.fit import LEVEL_MIN_LOCKED_BINS, fit_model, prepare_arrays
from search.estimators.model import MeasurementModel


def _ring(n=120, r=80.0, up=30.0):
    th = np.linspace(0, 2 * np.pi, n)
    return [Bin(float(i), r * np.cos(t), r * np.sin(t), up, 0, 0, 0, 30, 30, -40.0, 70.0, np.nan)
            for i, t in enumerate(th)]


def test_crb_scales_with_noise_profile():
    m = MeasurementModel()
    bins = _ring()
    k = len(m.knots_deg)
    flat = crb_rms_m(bins, replace(m, noise_log_scale=[0.0] * k), 10, 5)
    double = crb_rms_m(bins, replace(m, noise_log_scale=[float(np.log(2.0))] * k), 10, 5)
    assert np.isfinite(flat)
    # every bin's scale doubled: information / 4 on the position; the level prior (fixed) makes
    # it not exactly 2 in general, so compare with the prior made negligible too
    wide = replace(m, level_sd_db=1e6)
    f2 = crb_rms_m(bins, replace(wide, noise_log_scale=[0.0] * k), 10, 5)
    d2 = crb_rms_m(bins, replace(wide, noise_log_scale=[float(np.log(2.0))] * k), 10, 5)
    assert d2 == pytest.approx(2.0 * f2, rel=1e-6)
    assert double > 1.5 * flat


def test_crb_uses_azimuth_term():
    m = MeasurementModel(use_attitude=True)
    bins = _ring()
    plain = crb_rms_m(bins, m, 10, 5)
    az = replace(m, azimuth_cos_db=[6.0] * len(m.knots_deg), azimuth_sin_db=[6.0] * len(m.knots_deg))
    assert az.has_azimuth
    assert abs(crb_rms_m(bins, az, 10, 5) - plain) > 1e-3 * plain


def test_crb_degenerate_cases_stay_inf():
    m = MeasurementModel()
    unlocked = [replace(b, n_locked=0) for b in _ring()]
    assert crb_rms_m(unlocked, m, 10, 5) == float("inf")


def _flight(name, level, locked_s=None, seed=0, model=None):
    m = model or MeasurementModel()
    r = np.random.default_rng(seed)
    t = np.arange(0, 200, 0.1)
    e, n, u = 100 * np.cos(t / 30), 100 * np.sin(t / 30), np.full_like(t, 40.0)
    d = np.sqrt((e - 5) ** 2 + (n - 5) ** 2 + (u - m.rover_height_m) ** 2)
    el = np.degrees(np.arcsin((u - m.rover_height_m) / d))
    p = level + m.base_db(d, el) + r.normal(0, 3, len(t))
    q = np.full_like(t, 70.0)
    if locked_s is not None:
        q[t >= locked_s] = 10.0
    z = np.zeros_like(t)
    return prepare_arrays(name, t, e, n, u, z, z, z, p, q, 5.0, 5.0, m)


def test_fit_refuses_flight_without_locked_bins():
    flights = [_flight("a", 50, seed=1), _flight("b", 56, seed=2), _flight("dead", 90, locked_s=0.0, seed=3)]
    with pytest.raises(InputError, match="dead"):
        fit_model(flights)


def test_level_prior_ignores_flight_with_few_locked_bins():
    good = [_flight("a", 50, seed=1), _flight("b", 56, seed=2)]
    few = _flight("few", 90, locked_s=LEVEL_MIN_LOCKED_BINS // 2, seed=3)
    n = int(np.count_nonzero(few.valid & few.locked))
    assert 0 < n < LEVEL_MIN_LOCKED_BINS
    ref = fit_model(good)
    with_few = fit_model(good + [few])
    assert with_few.level_mean_db == pytest.approx(ref.level_mean_db, abs=0.3)
    assert with_few.level_sd_db == pytest.approx(ref.level_sd_db, abs=0.3)
