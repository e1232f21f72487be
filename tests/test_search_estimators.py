"""The estimators' parts: logsumexp, binning, the grid posterior on model data, the CRB, model TOML."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.special
import shapely

from search.errors import ConfigError
from search.estimators import GridPosterior, MeasurementModel, load_model
from search.estimators._logsum import logsumexp
from search.estimators.binning import Bin, Binner, bin_samples
from search.estimators.crb import crb_rms_m, position_fisher
from search.estimators.fit import FlightBins, fit_model
from search.estimators.model import antenna_direction_deg, antenna_elevation_deg, two_piece_t_logpdf
from search.field import Field

__all__: list[str] = []


@pytest.mark.parametrize("shape, axis", [((7,), None), ((40, 9), 1), ((40, 9), 0), ((5, 3), None)])
def test_logsumexp_matches_scipy(rng, shape, axis):
    a = rng.normal(0, 300, size=shape)
    np.testing.assert_allclose(logsumexp(a, axis=axis), scipy.special.logsumexp(a, axis=axis), rtol=1e-12)


def test_logsumexp_edges():
    assert logsumexp(np.array([-np.inf, -np.inf])) == -np.inf
    assert logsumexp(np.array([-np.inf, 0.0])) == 0.0
    a = np.array([[1e300, 1e300], [-np.inf, 2.0]])
    np.testing.assert_allclose(logsumexp(a, axis=1), scipy.special.logsumexp(a, axis=1))


def _series(rng, n=400):
    t = np.cumsum(rng.uniform(0.02, 0.045, n))
    cols = [rng.normal(0, 50, n), rng.normal(0, 50, n), rng.uniform(20, 60, n), rng.normal(0, 3, n),
            rng.normal(0, 3, n), rng.uniform(0, 360, n), rng.normal(-20, 5, n), rng.uniform(40, 73, n)]
    return t, cols


def test_streaming_binner_equals_batch(rng):
    t, cols = _series(rng)
    batch = bin_samples(t, *cols)
    b = Binner()
    stream = [x for x in (b.add(ti, *(c[i] for c in cols)) for i, ti in enumerate(t)) if x is not None]
    stream.append(b.flush())
    assert len(stream) == len(batch)
    for x, y in zip(stream, batch):
        for k in ("t_s", "east_m", "up_m", "yaw_deg", "n", "n_locked", "power_db", "quality_db"):
            assert getattr(x, k) == pytest.approx(getattr(y, k), nan_ok=True)


def test_level_flight_elevation_is_the_depression_angle():
    el = antenna_elevation_deg(np.array([30.0, 0.0]), np.array([40.0, 10.0]), np.array([-50.0, -10.0]))
    np.testing.assert_allclose(el, [45.0, 45.0])
    # a 20 deg bank towards the rover tilts the antenna plane by 20 deg
    tilted = antenna_elevation_deg(np.array([50.0]), np.array([0.0]), np.array([-50.0]), roll_deg=20.0)
    assert tilted[0] == pytest.approx(25.0, abs=1e-9)


def _model() -> MeasurementModel:
    """A testbed-like model with Gaussian-ish noise (large nu) for the synthetic checks."""
    m = load_model()
    return replace(m, nu=30.0, sigma_below_db=4.0, sigma_above_db=4.0, tempering=1.0,
                   novelty_radius_m=0.0, level_sd_db=2.0, level_span_db=8.0,
                   noise_log_scale=[0.0] * len(m.knots_deg))


def _bins_along(path, model, rover, level_db, rng, roll_deg=0.0):
    out = []
    for k, (e, n, u) in enumerate(path):
        de, dn, du = rover[0] - e, rover[1] - n, model.rover_height_m - u
        d = math.sqrt(de * de + dn * dn + du * du)
        el = antenna_elevation_deg(np.array([de]), np.array([dn]), np.array([du]), roll_deg)[0]
        p = level_db + float(model.base_db(np.array([d]), np.array([el]))[0]) + rng.normal(0, 4.0)
        out.append(Bin(float(k), e, n, u, roll_deg, 0.0, 0.0, 30, 30, p, 72.0))
    return out


def _circle(c, r, alt, k=60):
    a = np.linspace(0, 2 * np.pi, k, endpoint=False)
    return [(c[0] + r * math.sin(x), c[1] + r * math.cos(x), alt) for x in a]


def test_posterior_locates_a_rover_and_its_90_radius_is_calibrated(rng):
    """20 synthetic rovers drawn over the rover area, data from the model itself.

    Tolerance: the 90 % radius must hold the truth in >= 14 of 20 cases (a binomial with
    p = 0.9 gives fewer than 15 with probability ~1 %), and the mean error must stay < 25 m.
    """
    field = Field.load()
    model = _model()
    hits, errs = 0, []
    cx, cy = field.uav_area.centroid.x, field.uav_area.centroid.y
    path = _circle((cx, cy), 90.0, 40.0)
    x0, y0, x1, y1 = field.rover_area.bounds
    for _ in range(20):
        while True:
            rover = (rng.uniform(x0, x1), rng.uniform(y0, y1))
            if field.in_rover_area(*rover):
                break
        post = GridPosterior(model, field.rover_area, cell_m=8.0)
        for b in _bins_along(path, model, rover, model.level_mean_db + rng.normal(0, 2), rng):
            post.update(b)
        est = post.estimate()
        err = math.hypot(est.east_m - rover[0], est.north_m - rover[1])
        errs.append(err)
        hits += err <= est.radius90_m
    assert hits >= 14
    assert np.mean(errs) < 25.0


def test_crb_scales_with_data_and_tempering(rng):
    model = _model()
    rover = (-100.0, 100.0)
    bins = _bins_along(_circle((-150.0, 80.0), 80.0, 40.0), model, rover, model.level_mean_db, rng)
    c1 = crb_rms_m(bins, model, *rover)
    assert 0 < c1 < 50
    flat = replace(model, level_sd_db=1e6)   # without the level prior the bound scales exactly
    c0 = crb_rms_m(bins, flat, *rover)
    assert c0 >= c1
    assert crb_rms_m(bins * 4, flat, *rover) == pytest.approx(c0 / 2, rel=1e-6)
    assert crb_rms_m(bins, replace(flat, tempering=0.25), *rover) == pytest.approx(2 * c0, rel=1e-6)
    assert crb_rms_m(bins, replace(flat, tempering=0.25), *rover, tempered=False) == pytest.approx(c0, rel=1e-6)
    j = position_fisher(bins, model, *rover)
    np.testing.assert_allclose(j, j.T)
    assert np.all(np.linalg.eigvalsh(j) > 0)


def test_crb_is_infinite_when_the_path_cannot_locate():
    model = _model()
    one_point = [Bin(float(k), 0.0, 0.0, 40.0, 0.0, 0.0, 0.0, 30, 30, -20.0, 72.0) for k in range(10)]
    assert crb_rms_m(one_point, model, -100.0, 100.0) == math.inf
    assert crb_rms_m([], model, -100.0, 100.0) == math.inf


def test_crb_bounds_the_estimator_on_model_data(rng):
    """On data drawn from the model the posterior's RMS error cannot beat the bound by much.

    Tolerance: RMS error over 8 trials between 0.6 and 2.5 x the bound (the sampling spread of an RMS of
    8 draws is ~25 %; the 2 m grid adds quantisation, which only raises the error). The
    posterior runs on a 160 m box around the rover, which holds all its mass.
    """
    model = _model()
    rover = (-120.0, 110.0)
    box = shapely.box(rover[0] - 80, rover[1] - 80, rover[0] + 80, rover[1] + 80)
    path = _circle((-150.0, 90.0), 70.0, 45.0, k=40)
    crb = crb_rms_m(_bins_along(path, model, rover, model.level_mean_db, rng), model, *rover)
    sq = []
    for _ in range(8):
        post = GridPosterior(model, box, cell_m=2.0)
        for b in _bins_along(path, model, rover, model.level_mean_db, rng):
            post.update(b)
        est = post.estimate()
        sq.append((est.east_m - rover[0]) ** 2 + (est.north_m - rover[1]) ** 2)
    rms = math.sqrt(np.mean(sq))
    assert 0.6 * crb <= rms <= 2.5 * crb


def test_model_toml_round_trip(tmp_path):
    m = load_model()
    m.save(tmp_path / "m.toml")
    back = load_model(tmp_path / "m.toml")
    assert back.gain_db == pytest.approx(m.gain_db, abs=1e-4)
    assert back.tempering == pytest.approx(m.tempering) and back.use_attitude == m.use_attitude
    with pytest.raises(ConfigError, match="unknown keys"):
        MeasurementModel.from_dict({"bogus": 1})
    with pytest.raises(ConfigError, match="sigma_below_db must be > 0"):
        replace(m, sigma_below_db=0.0)


def test_noise_profile_scales_the_residual_density():
    m = replace(load_model(), noise_log_scale=[math.log(2.0) if k < 20 else 0.0 for k in load_model().knots_deg])
    r = np.array([[-9.0, -1.0, 0.5, 3.0], [-9.0, -1.0, 0.5, 3.0]])
    el = np.array([[5.0], [60.0]])
    got = m.locked_loglik(r, el)
    lo = two_piece_t_logpdf(r[0], 2 * m.sigma_below_db, 2 * m.sigma_above_db, m.nu)
    hi = two_piece_t_logpdf(r[1], m.sigma_below_db, m.sigma_above_db, m.nu)
    np.testing.assert_allclose(got, np.vstack([lo, hi]), rtol=1e-12)
    np.testing.assert_allclose(m.locked_loglik(r[1]), hi, rtol=1e-12)
    # the density still integrates to one with a scaled profile
    x = np.linspace(-400, 400, 400001)
    dens = np.exp(m.locked_loglik(x, np.full_like(x, 5.0)))
    assert float(np.sum(dens) * (x[1] - x[0])) == pytest.approx(1.0, abs=2e-3)
    with pytest.raises(ConfigError, match="noise_log_scale"):
        replace(m, noise_log_scale=[0.0])


def test_level_floor_and_lock_width_scale():
    m = load_model()
    levels = m.level_grid()
    pure = np.exp(replace(m, level_floor=0.0).level_log_prior(levels))
    z = (levels - m.level_mean_db) / m.level_sd_db
    np.testing.assert_allclose(pure, np.exp(-0.5 * z * z) / np.exp(-0.5 * z * z).sum(), rtol=1e-12)
    floored = np.exp(replace(m, level_floor=0.1).level_log_prior(levels))
    assert floored.sum() == pytest.approx(1.0) and floored.min() >= 0.1 / len(levels) * (1 - 1e-12)
    # widening the lock logistic moves P(unlocked) towards 1/2 on both sides of the midpoint
    pred = m.lock_mid_db + np.array([-6.0, 6.0])
    p1 = np.exp(replace(m, lock_width_scale=1.0).lock_logprob(pred, False))
    p2 = np.exp(replace(m, lock_width_scale=2.0).lock_logprob(pred, False))
    assert p2[0] < p1[0] and p2[1] > p1[1]
    with pytest.raises(ConfigError, match="level_floor"):
        replace(m, level_floor=1.0)


def _synthetic_flight(rng, model, name, level_db, sd_at):
    """Locked bins with a known gain, level and elevation-dependent Gaussian scatter."""
    n = 600
    el = rng.uniform(0.0, 80.0, n)
    d = rng.uniform(30.0, 300.0, n)
    p = level_db + model.base_db(d, el) + rng.normal(0.0, 1.0, n) * sd_at(el)
    ones = np.ones(n, bool)
    return FlightBins(name, [], 0.0, 0.0, d, el, ones, p, np.ones(n), ones)


def test_fit_recovers_an_elevation_noise_profile(rng):
    """Scatter 2x larger below 15 deg than above 30 deg: the fitted profile must say so.

    Tolerance: the fitted ratio of scales (5 deg vs 40 deg) within 1.6-2.5 (the true 2.0;
    2400 draws give ~3 % sampling error, the smoothness penalty and the ridge shrink it a
    little); the gain at 5 deg within 1 dB; without the profile option the scales are flat.
    """
    truth = replace(load_model(), nu=30.0)
    sd = lambda el: np.where(el < 15.0, 6.0, np.where(el > 30.0, 3.0, 6.0 - 3.0 * (el - 15.0) / 15.0))  # noqa: E731
    flights = [_synthetic_flight(rng, truth, f"f{k}", 55.0 + 2 * k, sd) for k in range(4)]
    base = MeasurementModel(knots_deg=truth.knots_deg, nu=30.0)
    fitted = fit_model(flights, base, smooth=2.0, noise_smooth=5.0)
    ratio = float(fitted.noise_scale(5.0) / fitted.noise_scale(40.0))
    assert 1.6 <= ratio <= 2.5
    assert float(fitted.gain(5.0) - fitted.gain(40.0)) == pytest.approx(float(truth.gain(5.0) - truth.gain(40.0)), abs=1.0)
    flat = fit_model(flights, base, smooth=2.0)
    assert flat.noise_log_scale == [0.0] * len(base.knots_deg)


def test_antenna_direction_bearing_and_elevation(rng):
    """The body-frame bearing is 0 at the nose, 90 at the right wing; the elevation is unchanged."""
    d = rng.normal(0.0, 50.0, (3, 40))
    for roll, pitch, yaw in ((0.0, 0.0, 0.0), (7.0, -4.0, 123.0), (-15.0, 9.0, 301.0)):
        el, _ = antenna_direction_deg(d[0], d[1], d[2], roll, pitch, yaw)
        np.testing.assert_allclose(el, antenna_elevation_deg(d[0], d[1], d[2], roll, pitch, yaw), atol=1e-9)
    # nose east (yaw 90), rover east: dead ahead; nose north, rover east: right wing; rover west: left
    one = np.array([1.0])
    assert antenna_direction_deg(10 * one, 0 * one, -5 * one, yaw_deg=90.0)[1][0] == pytest.approx(0.0, abs=1e-9)
    assert antenna_direction_deg(10 * one, 0 * one, -5 * one)[1][0] == pytest.approx(90.0)
    assert antenna_direction_deg(-10 * one, 0 * one, -5 * one)[1][0] == pytest.approx(-90.0)


def test_azimuth_term_enters_the_prediction_only_when_set():
    m = load_model()
    d, el = np.array([100.0, 100.0]), np.array([40.0, 40.0])
    flat = replace(m, azimuth_cos_db=[0.0] * 13, azimuth_sin_db=[0.0] * 13)
    np.testing.assert_allclose(flat.base_db(d, el, np.array([0.0, 180.0])), flat.base_db(d, el))
    tilted = replace(flat, azimuth_cos_db=[3.0] * 13)
    diff = tilted.base_db(d, el, np.array([0.0, 180.0])) - flat.base_db(d, el)
    np.testing.assert_allclose(diff, [3.0, -3.0], atol=1e-12)
    with pytest.raises(ConfigError, match="azimuth_sin_db"):
        replace(flat, azimuth_sin_db=[0.0])


def test_fit_recovers_a_bearing_harmonic(rng):
    """A 3 dB first harmonic of the bearing (nose-on strongest) at every elevation is recovered.

    Tolerance: 0.5 dB on the cos term at 40 deg (2400 draws of 4 dB scatter give ~0.1 dB
    sampling error; the ridge shrinks it by well under 0.1 dB), the sin term within 0.5 dB of 0.
    """
    truth = replace(load_model(), nu=30.0, azimuth_cos_db=[3.0] * 13, azimuth_sin_db=[0.0] * 13)
    flights = []
    for k in range(4):
        n = 600
        el, d, az = rng.uniform(0.0, 80.0, n), rng.uniform(30.0, 300.0, n), rng.uniform(-180.0, 180.0, n)
        p = 55.0 + 2 * k + truth.base_db(d, el, az) + rng.normal(0.0, 4.0, n)
        ones = np.ones(n, bool)
        flights.append(FlightBins(f"f{k}", [], 0.0, 0.0, d, el, ones, p, np.ones(n), ones, az))
    base = MeasurementModel(knots_deg=truth.knots_deg, nu=30.0)
    fitted = fit_model(flights, base, smooth=2.0, azimuth_smooth=5.0)
    assert float(np.interp(40.0, fitted.knots_deg, fitted.azimuth_cos_db)) == pytest.approx(3.0, abs=0.5)
    assert float(np.interp(40.0, fitted.knots_deg, fitted.azimuth_sin_db)) == pytest.approx(0.0, abs=0.5)
    high = fit_model(flights, base, smooth=2.0, azimuth_smooth=5.0, azimuth_min_deg=20.0)
    assert np.all(np.asarray(high.azimuth_cos_db)[np.asarray(high.knots_deg) < 20.0] == 0.0)
    assert not fit_model(flights, base, smooth=2.0).has_azimuth


def test_core_mean_ignores_a_thin_far_tail():
    """95 % of the mass on one cell, 5 % spread far away: the 0.9-mass mean sits on the cell."""
    area = shapely.box(0.0, 0.0, 200.0, 200.0)
    post = GridPosterior(replace(load_model(), mean_mass=0.9), area, 10.0)
    near = int(np.argmin(np.hypot(post.cells[:, 0] - 15.0, post.cells[:, 1] - 15.0)))
    far = np.hypot(post.cells[:, 0] - 15.0, post.cells[:, 1] - 15.0) > 150.0
    p = np.full(len(post.cells), 1e-15)
    p[far] = 0.05 / far.sum()
    p[near] = 0.95
    post.loglik = np.log(p)[:, None] * np.ones((1, len(post.levels)))
    est = post.estimate()
    assert (est.east_m, est.north_m) == pytest.approx((15.0, 15.0), abs=1e-6)
    post.model = replace(post.model, mean_mass=1.0)
    plain = post.estimate()
    assert plain.east_m == pytest.approx(float(p @ post.cells[:, 0]), rel=1e-9) and plain.east_m > 20.0
    with pytest.raises(ConfigError, match="mean_mass"):
        replace(load_model(), mean_mass=0.0)
