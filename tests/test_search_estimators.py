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
from search.estimators.model import antenna_elevation_deg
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
    return replace(load_model(), nu=30.0, sigma_below_db=4.0, sigma_above_db=4.0, tempering=1.0,
                   novelty_radius_m=0.0, level_sd_db=2.0, level_span_db=8.0)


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
