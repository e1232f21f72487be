"""Review 9 of search.estimators: model validation, log-sigmoid, binning, core mean, replay take-off."""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import box

from search.errors import ConfigError, InputError
from search.estimators.bayes import GridPosterior
from search.estimators.binning import Binner, bin_samples
from search.estimators.model import DEFAULT_MODEL, load_model
from search.estimators.replay import time_zero
from search.flightlogs import read_flight

FLIGHTS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "afar2023" / "flights"


# 1. model TOML validation ---------------------------------------------------------------
def _toml_with(tmp_path, key, val):
    txt = re.sub(rf"^{key} = .*$", f"{key} = {val}", DEFAULT_MODEL.read_text(), flags=re.M)
    p = tmp_path / "m.toml"
    p.write_text(txt)
    return p


@pytest.mark.parametrize("key,val", [("level_sd_db", "0"), ("level_span_db", "-1"), ("full_weight_locked", "0"),
                                     ("full_weight_locked", "-15"), ("novelty_count", "0"), ("nu", "inf"),
                                     ("sigma_below_db", "inf"), ("level_mean_db", "nan"),
                                     ("path_loss_exponent", "nan")])
def test_model_toml_rejects_bad_scalar(tmp_path, key, val):
    with pytest.raises(ConfigError, match=key):
        load_model(_toml_with(tmp_path, key, val))


@pytest.mark.parametrize("key", ["gain_db", "knots_deg"])
def test_model_toml_rejects_nan_in_list(tmp_path, key):
    v = [str(x) for x in getattr(load_model(), key)]
    v[3] = "nan"
    with pytest.raises(ConfigError, match=key):
        load_model(_toml_with(tmp_path, key, "[" + ", ".join(v) + "]"))


def test_shipped_models_still_load():
    shipped = sorted(DEFAULT_MODEL.parent.glob("*.toml"))
    # the four models shipped now (a glob that finds nothing must not pass)
    assert len(shipped) >= 4 and DEFAULT_MODEL in shipped, shipped
    assert {"sim-free.toml", "sim-testbed.toml", "sim-twin2023.toml", "testbed2023.toml"} <= {p.name for p in shipped}
    for p in shipped:
        load_model(p)


# 2. lock_floor = 0: stable log-sigmoid --------------------------------------------------
def test_lock_logprob_without_floor_is_finite_and_exact():
    m = replace(load_model(), lock_floor=0.0)
    x = np.array([-45.0, -30.0, 0.0, 30.0, 38.0, 45.0])
    pred = m.lock_mid_db + x * m.lock_width_db * m.lock_width_scale
    np.testing.assert_allclose(m.lock_logprob(pred, False), -np.logaddexp(0, x), rtol=1e-12)
    np.testing.assert_allclose(m.lock_logprob(pred, True), -np.logaddexp(0, -x), rtol=1e-12)


# 3. NaN power in a locked bin -----------------------------------------------------------
def test_nan_locked_reading_is_ignored():
    n = 30
    t = np.linspace(0, 0.95, n)
    z = np.zeros(n)
    p = np.full(n, -20.0)
    p[5] = np.nan
    b, = bin_samples(t, z, z, z + 40, z, z, z, p, np.full(n, 70.0))
    assert b.power_db == -20.0 and b.n_locked == 30
    p[:] = np.nan
    b, = bin_samples(t, z, z, z + 40, z, z, z, p, np.full(n, 70.0))
    assert np.isnan(b.power_db)


# 4. unsorted times ----------------------------------------------------------------------
def test_bin_samples_rejects_unsorted_times():
    t = np.array([0.1, 1.2, 0.5, 1.7])
    z = np.zeros(4)
    with pytest.raises(InputError, match="reading 2"):
        bin_samples(t, z, z, z + 40, z, z, z, z - 20, z + 70)


# 5. auto spacing robust to near-duplicate time stamps -----------------------------------
def test_auto_spacing_ignores_near_duplicate_stamp():
    t = np.round(0.01 + np.arange(0, 100) * 0.05, 6)
    t = np.insert(t, 31, t[30] + 1e-5)   # a near-duplicate reading (real logs have 15-22 per flight)
    bn = Binner(1.0, 60.0, period_s="auto")
    closed_at = []
    for ti in t:
        for b in bn.push(float(ti), 0, 0, 50, 0, 0, 0, -20.0, 70.0):
            closed_at.append((b.t_s, float(ti)))
    assert bn._spacing == pytest.approx(0.05, abs=1e-4)
    z = np.zeros(len(t))
    batch = bin_samples(t, z, z, z + 50, z, z, z, z - 20, z + 70)
    assert [b.t_s for b in batch] == [c[0] for c in closed_at]
    # after the duplicate every bin still closes with its own last reading (early), not one reading late
    assert all(last == at for last, at in closed_at[1:])


def test_auto_spacing_regular_readings_unchanged():
    t = np.arange(400) * (1 / 30.5)
    bn = Binner(1.0, 60.0, period_s="auto")
    for ti in t:
        bn.push(float(ti), 0, 0, 50, 0, 0, 0, -20.0, 70.0)
    assert bn._spacing == np.diff(t).min()


# 6. ties at the mean_mass cutoff --------------------------------------------------------
def test_core_mean_keeps_ties_at_cutoff():
    g = GridPosterior(replace(load_model(), mean_mass=0.5), box(0, 0, 100, 100), 10.0)
    e = g.estimate()
    assert e.east_m == pytest.approx(50.0) and e.north_m == pytest.approx(50.0)


# 7. take-off after the last row ---------------------------------------------------------
@pytest.mark.skipif(not (FLIGHTS / "testbed_team309_loc2.csv").exists(), reason="shared flights absent")
def test_takeoff_after_last_row_refused(tmp_path):
    src = FLIGHTS / "testbed_team309_loc2.csv"
    dst = tmp_path / "late.csv"
    lines = src.read_text().splitlines()[:200]
    dst.write_text("\n".join(lines) + "\n")
    meta = json.loads((FLIGHTS / "testbed_team309_loc2.json").read_text())
    meta["takeoff_t_s"] = 5000
    (tmp_path / "late.json").write_text(json.dumps(meta))
    log = read_flight(dst)
    with pytest.raises(InputError, match="takeoff_t_s"):
        time_zero(log)
    meta["takeoff_t_s"] = 1.0
    (tmp_path / "late.json").write_text(json.dumps(meta))
    assert time_zero(read_flight(dst))[1] == "takeoff"


def test_estimate_stays_in_a_non_convex_rover_area():
    """An L-shaped area with the mass at the ends of its two arms: the mean falls in the notch;
    the estimate is the area's nearest point to it, and its radius is measured from there."""
    from shapely.geometry import Point, Polygon

    area = Polygon([(0, 0), (100, 0), (100, 20), (20, 20), (20, 100), (0, 100)])
    g = GridPosterior(load_model(), area, 10.0)
    ends = [int(np.argmin(np.hypot(g.cells[:, 0] - x, g.cells[:, 1] - y))) for x, y in ((95, 10), (10, 95))]
    g.loglik[:] = -50.0
    g.loglik[ends, :] = 0.0
    mean = g.cell_posterior() @ g.cells
    assert not area.covers(Point(*mean))  # the plain mean: in the notch, outside the area
    est = g.estimate()
    assert area.covers(Point(est.east_m, est.north_m))
    assert Point(est.east_m, est.north_m).distance(Point(*mean)) == pytest.approx(area.distance(Point(*mean)))
    r = np.hypot(g.cells[ends, 0] - est.east_m, g.cells[ends, 1] - est.north_m)
    assert est.radius90_m >= r.max()  # both arms' ends lie within the 90 % radius


def test_estimate_in_a_convex_area_is_the_plain_mean():
    g = GridPosterior(load_model(), box(0, 0, 100, 100), 10.0)
    g.loglik[:, :] = np.random.default_rng(3).normal(size=g.loglik.shape)
    mean = g.cell_posterior() @ g.cells
    est = g.estimate()
    assert (est.east_m, est.north_m) == (float(mean[0]), float(mean[1]))
