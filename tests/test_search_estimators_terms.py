"""The optional terms of the estimator's measurement model: distance excess loss and off-lock power.

Both default off: a model file without their keys must load and score bins exactly as before.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest
import shapely

from search.errors import ConfigError
from search.estimators import GridPosterior, MeasurementModel, load_model
from search.estimators.binning import Bin, Binner, bin_samples
from search.estimators.fit import FlightBins, _fit_offlock, fit_model
from search.estimators.model import DATA_DIR, two_piece_t_logpdf

NEW_KEYS = ("excess_knots_m", "excess_loss_db", "offlock_weight", "offlock_floor_db", "offlock_intercept_db",
            "offlock_slope", "offlock_sigma_db")


def _old_style_model() -> MeasurementModel:
    """The shipped real-flight model with every new key removed (a model file from before them)."""
    d = tomllib.loads((DATA_DIR / "testbed2023.toml").read_text())["model"]
    return MeasurementModel.from_dict({k: v for k, v in d.items() if k not in NEW_KEYS})


def _bin(power_db=float("nan"), n_locked=0, unl=float("nan")) -> Bin:
    return Bin(0.0, 10.0, -20.0, 40.0, 2.0, -1.0, 30.0, 30, n_locked, power_db, 50.0, unl)


def test_model_without_the_new_keys_scores_bins_as_before():
    """No excess loss, no off-lock term: base_db and bin_loglik are the old formulas."""
    m = _old_style_model()
    assert m.excess_knots_m is None and m.excess_loss_db is None and not m.has_offlock
    for name in ("sim-testbed", "sim-twin2023", "sim-free"):
        sim = load_model(name)
        assert sim.excess_knots_m is None and not sim.has_offlock
    d, el = np.array([3.0, 80.0, 200.0, 450.0]), np.array([70.0, 30.0, 8.0, 2.0])
    np.testing.assert_allclose(m.base_db(d, el), -20.0 * np.log10(d) + m.gain(el), rtol=0, atol=1e-12)
    post = GridPosterior(m, shapely.box(-100.0, -100.0, 100.0, 100.0), 20.0)
    dist, el_c, az = post.geometry(10.0, -20.0, 40.0, 2.0, -1.0, 30.0)
    pred = (-20.0 * np.log10(np.maximum(dist, 1.0)) + m.gain(el_c))[:, None] + post.levels[None, :]
    # an unlocked bin with an off-lock reading: only P(unlocked | predicted) counts
    got = post.bin_loglik(_bin(unl=-30.0))
    np.testing.assert_allclose(got, m.tempering * m.lock_logprob(pred, False), rtol=1e-12)
    locked = post.bin_loglik(_bin(-20.0, 30, -40.0))
    ref = m.locked_loglik(-20.0 - pred, el_c[:, None]) + m.lock_logprob(pred, True)
    np.testing.assert_allclose(locked, m.tempering * ref, rtol=1e-12)


def test_new_keys_round_trip_and_validation(tmp_path):
    m = replace(load_model(), excess_knots_m=[100.0, 200.0, 300.0], excess_loss_db=[0.0, 2.0, 6.0],
                offlock_weight=0.5, offlock_floor_db=-48.0, offlock_intercept_db=-31.0, offlock_slope=0.6,
                offlock_sigma_db=4.5)
    m.save(tmp_path / "m.toml")
    back = load_model(tmp_path / "m.toml")
    assert back.excess_loss_db == pytest.approx(m.excess_loss_db, abs=1e-4)
    assert back.offlock_slope == pytest.approx(0.6) and back.offlock_weight == pytest.approx(0.5)
    plain = replace(load_model(), excess_knots_m=None, excess_loss_db=None)
    plain.save(tmp_path / "p.toml")
    assert "excess" not in (tmp_path / "p.toml").read_text()
    assert load_model(tmp_path / "p.toml").excess_knots_m is None
    with pytest.raises(ConfigError, match="go together"):
        replace(m, excess_loss_db=None)
    with pytest.raises(ConfigError, match="increase"):
        replace(m, excess_knots_m=[100.0, 100.0, 300.0])
    with pytest.raises(ConfigError, match="offlock_weight"):
        replace(m, offlock_weight=-1.0)


def test_excess_loss_enters_the_prediction():
    m = replace(_old_style_model(), excess_knots_m=[125.0, 225.0, 325.0], excess_loss_db=[0.0, 4.0, 10.0])
    d, el = np.array([50.0, 125.0, 175.0, 325.0, 600.0]), np.full(5, 10.0)
    diff = _old_style_model().base_db(d, el) - m.base_db(d, el)
    np.testing.assert_allclose(diff, [0.0, 0.0, 2.0, 10.0, 10.0], atol=1e-12)
    zero = replace(m, excess_loss_db=[0.0, 0.0, 0.0])
    np.testing.assert_allclose(zero.base_db(d, el), _old_style_model().base_db(d, el), atol=1e-12)


def _flights(rng, truth, n_flights=4, n=600, unl_signal=True):
    out = []
    for k in range(n_flights):
        el, d = rng.uniform(0.0, 80.0, n), rng.uniform(30.0, 400.0, n)
        lv = 55.0 + 2 * k
        p = lv + truth.base_db(d, el) + rng.normal(0.0, 3.0, n)
        locked = rng.uniform(size=n) < 0.7
        pu = (truth.offlock_mean_db(lv + truth.base_db(d, el)) if unl_signal else np.full(n, -30.0))
        pu = pu + rng.normal(0.0, 3.0, n)
        out.append(FlightBins(f"f{k}", [], 0.0, 0.0, d, el, locked, np.where(locked, p, np.nan), np.ones(n),
                              np.ones(n, bool), None, np.where(locked, np.nan, pu)))
    return out


def test_fit_recovers_a_distance_excess_loss(rng):
    """6 dB of excess loss from 125 to 325 m, elevation and distance drawn independently.

    Tolerance: 1.5 dB at 325 m and 0.8 dB at 175 m (2400 bins of 3 dB scatter give ~0.2 dB
    sampling error; the smoothness penalty and ridge shrink the kinks a little).
    """
    knots = [125.0, 175.0, 225.0, 275.0, 325.0, 375.0]
    truth = replace(_old_style_model(), nu=30.0, excess_knots_m=knots, excess_loss_db=[0.0, 1.5, 3.0, 4.5, 6.0, 6.0])
    base = MeasurementModel(knots_deg=truth.knots_deg, nu=30.0)
    fitted = fit_model(_flights(rng, truth), base, smooth=2.0, excess_knots_m=knots, excess_smooth=1.0)
    assert fitted.excess_loss_db[0] == 0.0
    assert fitted.excess_loss_db[4] == pytest.approx(6.0, abs=1.5)
    assert fitted.excess_loss_db[1] == pytest.approx(1.5, abs=0.8)
    assert fit_model(_flights(rng, truth), base, smooth=2.0).excess_knots_m is None


def test_offlock_term_neutral_without_information():
    """Weight 0: no term at all; slope 0 (no signal): the same constant for every cell and level."""
    m = _old_style_model()
    area = shapely.box(-100.0, -100.0, 100.0, 100.0)
    off = GridPosterior(m, area, 20.0).bin_loglik(_bin(unl=-25.0))
    flat = GridPosterior(replace(m, offlock_weight=1.0, offlock_slope=0.0), area, 20.0).bin_loglik(_bin(unl=-25.0))
    delta = flat - off
    np.testing.assert_allclose(delta, delta.flat[0], atol=1e-12)
    # with a slope the term ranks cells: density of the residual around the power sum
    on = replace(m, offlock_weight=0.5, offlock_slope=0.6, offlock_intercept_db=-31.0, offlock_floor_db=-48.0,
                 offlock_sigma_db=4.0)
    pred = np.array([-40.0, 0.0, 10.0])
    mu = 10 * np.log10(10 ** (-4.8) + 10 ** ((-31.0 + 0.6 * pred) / 10))
    np.testing.assert_allclose(on.offlock_mean_db(pred), mu, rtol=1e-12)
    np.testing.assert_allclose(on.offlock_loglik(-28.0, pred), two_piece_t_logpdf(-28.0 - mu, 4.0, 4.0, on.nu))
    post = GridPosterior(on, area, 20.0)
    got = post.bin_loglik(_bin(unl=-28.0)) - GridPosterior(m, area, 20.0).bin_loglik(_bin(unl=-28.0))
    dist, el, _ = post.geometry(10.0, -20.0, 40.0, 2.0, -1.0, 30.0)
    full = on.base_db(dist, el)[:, None] + post.levels[None, :]
    np.testing.assert_allclose(got, on.tempering * 0.5 * on.offlock_loglik(-28.0, full), rtol=1e-10)


def test_offlock_fit_finds_a_signal_only_where_there_is_one(rng):
    """Off-lock power that follows the signal is fitted (slope ~ truth); pure noise gives weight 0."""
    truth = replace(_old_style_model(), nu=30.0, offlock_weight=1.0, offlock_floor_db=-60.0,
                    offlock_intercept_db=-30.0, offlock_slope=0.8, offlock_sigma_db=3.0)
    flights = _flights(rng, truth)
    levels = np.array([55.0, 57.0, 59.0, 61.0])
    got = _fit_offlock(flights, truth, levels)
    assert got["offlock_weight"] > 0 and got["offlock_slope"] == pytest.approx(0.8, abs=0.1)
    assert _fit_offlock(_flights(rng, truth, unl_signal=False), truth, levels) == {}
    base = MeasurementModel(knots_deg=truth.knots_deg, nu=30.0)
    assert not fit_model(_flights(rng, truth, unl_signal=False), base, smooth=2.0, offlock=True).has_offlock
    assert not fit_model(flights, base, smooth=2.0).has_offlock


def test_bins_keep_the_median_power_of_unlocked_readings(rng):
    n = 300
    t = np.cumsum(rng.uniform(0.02, 0.045, n))
    cols = [rng.normal(0, 50, n), rng.normal(0, 50, n), rng.uniform(20, 60, n), rng.normal(0, 3, n),
            rng.normal(0, 3, n), rng.uniform(0, 360, n), rng.normal(-20, 5, n), rng.uniform(40, 73, n)]
    batch = bin_samples(t, *cols)
    b = Binner()
    stream = [x for x in (b.add(ti, *(c[i] for c in cols)) for i, ti in enumerate(t)) if x is not None]
    stream.append(b.flush())
    key = np.floor(t).astype(int)
    for x, y, k in zip(stream, batch, np.unique(key)):
        assert x.power_unlocked_db == pytest.approx(y.power_unlocked_db, nan_ok=True)
        s = (key == k) & (cols[7] < 60.0)
        ref = float(np.median(cols[6][s])) if s.any() else math.nan
        assert y.power_unlocked_db == pytest.approx(ref, nan_ok=True)


def test_the_inner_grid_crosses_fit_and_estimator_settings_and_splits_them_back():
    """The inner cross-validation's grid holds every (fit setting, estimator setting) pair, fit
    settings outermost, and a chosen pair splits into the fit's keywords and the model's fields."""
    from dataclasses import fields

    from search.estimators.__main__ import CANDIDATES, FIT_CANDIDATES, _split, settings_grid
    from search.estimators.model import MeasurementModel

    grid = settings_grid()
    assert len(grid) == len(FIT_CANDIDATES) * len(CANDIDATES)
    assert grid[0] == {**FIT_CANDIDATES[0], **CANDIDATES[0]}
    assert grid[len(CANDIDATES)] == {**FIT_CANDIDATES[1], **CANDIDATES[0]}
    model_fields = {f.name for f in fields(MeasurementModel)}
    for chosen in grid:
        fit_kw, model_kw = _split(chosen)
        assert set(fit_kw) == {"excess_smooth"} and set(model_kw) <= model_fields
        assert {**fit_kw, **model_kw} == chosen


def test_lofo_with_inner_tempering_fits_each_fold_on_the_other_flights_only(monkeypatch):
    """``lofo(tempering="inner")``: the held-out flight's model, tempering included, comes from
    ``fit_flights`` on the other flights; ``folds`` replays only the flights named."""
    from pathlib import Path

    import search.estimators.__main__ as est
    from search.field import Field

    flights = sorted(Path("../shared/data/afar2023/flights").glob("testbed_*.csv"))[:3]
    if not flights:
        pytest.skip("the shared flights are not here")
    calls = []

    def fake_fit_flights(paths, field, *, fbs=None, selection_tempering=None, **kw):
        calls.append(([p.name for p in paths], len(fbs), selection_tempering))
        chosen = {"excess_smooth": 10.0, "level_floor": 0.0, "lock_width_scale": 2.0}
        return replace(load_model(), tempering=0.35), {"settings": chosen, "settings_mean_final_m": {"x": 1.0}}

    monkeypatch.setattr(est, "fit_flights", fake_fit_flights)
    recs = est.lofo(flights, Field.load(), tempering="inner", folds=[1])
    assert calls == [([flights[0].name, flights[2].name], 2, load_model().tempering)]
    assert len(recs) == 1 and recs[0]["flight"] == flights[1].stem
    assert recs[0]["model_tempering"] == 0.35 and recs[0]["settings"]["lock_width_scale"] == 2.0
    for bad in ({"tempering": "outer"}, {"tempering": "inner", "settings": "shipped"}):
        with pytest.raises(est.SearchError, match="lofo: tempering"):
            est.lofo(flights, Field.load(), **bad)
    with pytest.raises(SystemExit):
        est.main(["lofo", "--tempering", "warm"])
