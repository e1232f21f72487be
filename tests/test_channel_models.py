"""The separate channel models: each seeded, checked against closed forms or statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from channel.antenna import PATTERN_TABLE, derive_pattern_table, pattern_gain_db
from channel.dropout import DropoutProcess
from channel.errors import ConfigError
from channel.fading import RicianFading
from channel.propagation import (
    free_space_gain_db,
    fresnel_reflection,
    roughness_factor,
    two_ray_geometry,
    wavelength_m,
)
from channel.shadowing import ShadowField


def test_free_space_loss_at_3_4_ghz():
    # Friis: 20 log10(4 pi d f / c) = 83.07 dB at 100 m, +6.02 dB per doubling
    assert free_space_gain_db(100.0, 3.4e9) == pytest.approx(-83.07, abs=0.01)
    assert free_space_gain_db(200.0, 3.4e9) - free_space_gain_db(100.0, 3.4e9) == pytest.approx(-6.0206, abs=1e-3)


def test_fresnel_limits():
    # grazing incidence reflects with -1; normal incidence, lossless ground: (1 - sqrt(eps)) / (1 + sqrt(eps))
    for pol in ("vertical", "horizontal"):
        assert fresnel_reflection(1e-6, 3.4e9, 15.0, 0.005, pol) == pytest.approx(-1.0, abs=1e-4)
    g_h = fresnel_reflection(math.pi / 2, 3.4e9, 9.0, 0.0, "horizontal")
    assert g_h == pytest.approx((1 - 3) / (1 + 3))
    # vertical polarisation has a Brewster dip near atan(1/sqrt(eps)) for a lossless ground
    psi = np.radians(np.linspace(1, 89, 881))
    mag = np.abs(fresnel_reflection(psi, 3.4e9, 9.0, 0.0, "vertical"))
    assert np.degrees(psi[np.argmin(mag)]) == pytest.approx(np.degrees(np.arctan(1 / 3)), abs=0.2)
    assert mag.min() < 1e-2
    assert roughness_factor(0.3, 3.4e9, 0.0) == 1.0 and roughness_factor(0.3, 3.4e9, 0.1) < 0.1


def test_two_ray_far_field_approaches_fourth_power():
    """Coherent sum 1 + Gamma e^{-jk(d2-d1)} with Gamma = -1: |.| -> 2 sin(2 pi h1 h2 / (lambda d))."""
    lam = wavelength_m(3.4e9)
    d1, d2, psi, _ = two_ray_geometry([0, 0, 1.5], [5000.0, 0, 2.0])
    ratio = 1 + fresnel_reflection(psi, 3.4e9, 15.0, 0.005) * (d1 / d2) * np.exp(-2j * np.pi * (d2 - d1) / lam)
    expected = 2 * np.sin(2 * np.pi * 1.5 * 2.0 / (lam * 5000.0))
    assert abs(ratio) == pytest.approx(expected, rel=0.05)


def test_antenna_patterns():
    assert pattern_gain_db("dipole", 90.0) == pytest.approx(2.15, abs=0.01)
    assert pattern_gain_db("dipole", 0.0) == pytest.approx(-40.0)
    assert pattern_gain_db("isotropic", [0, 45]).tolist() == [0.0, 0.0]
    sa = pattern_gain_db("sa1400", np.arange(0, 181, 1.0))
    # measured axis convention: the deepest null is on the theta = 0 axis, the other end weaker
    assert np.argmin(sa) == 0 and sa[0] < -19 and sa[180] == pytest.approx(-12.0, abs=0.2)
    assert 115 <= np.argmax(sa) <= 140
    with pytest.raises(ConfigError):
        pattern_gain_db("yagi", 0.0)


def test_shipped_pattern_table_is_derived_from_the_chamber_files(shared_data):
    text = PATTERN_TABLE.read_text().splitlines()
    rows = np.array([[float(v) for v in line.split(",")] for line in text if line[0].isdigit()])
    for col, name in ((1, "SA-1400-5900_3400MHz.txt"), (2, "RM-WB1-DN-BLK_right-side-up_3400MHz.txt")):
        theta, gain = derive_pattern_table(shared_data / "antennas" / name)
        np.testing.assert_allclose(rows[:, 0], theta)
        np.testing.assert_allclose(rows[:, col], gain, atol=0.006)  # rounded to 0.01 dB


@pytest.mark.parametrize("kernel", ["gaussian", "exponential"])
def test_shadowing_statistics_and_revisits(kernel):
    """Pooled over 400 realisations: std within 10 % of sigma, correlation at the correlation
    distance within 0.12 of 1/e (the sampling spread of 400 pairs is ~0.05), and a revisited
    point sees exactly the same value."""
    rng = np.random.default_rng(3)
    pts = np.array([[0.0, 0.0, 30.0], [20.0, 0.0, 30.0], [0.0, 0.0, 30.0]])
    vals = np.array([ShadowField(6.0, 20.0, rng, 256, kernel)(pts) for _ in range(400)])
    assert np.all(vals[:, 0] == vals[:, 2])
    assert vals[:, 0].std() == pytest.approx(6.0, rel=0.1)
    corr = np.corrcoef(vals[:, 0], vals[:, 1])[0, 1]
    assert corr == pytest.approx(math.exp(-1), abs=0.12)
    assert np.all(ShadowField(0.0, 20.0, rng)(pts) == 0.0)


def test_rician_fading_mean_power_and_k():
    """Mean |h|^2 is 1 within 3 %; the specular/diffuse split gives K within 1.5 dB (100 realisations)."""
    rng = np.random.default_rng(4)
    powers, ks = [], []
    for _ in range(100):
        f = RicianFading(6.0, 32, rng)
        h = f.gains(np.linspace(0.0, 200.0, 4000))
        powers.append(np.mean(np.abs(h) ** 2))
        diffuse = h - f.los_amplitude
        ks.append(f.los_amplitude ** 2 / np.mean(np.abs(diffuse) ** 2))
    assert np.mean(powers) == pytest.approx(1.0, rel=0.03)
    assert 10 * np.log10(np.mean(ks)) == pytest.approx(6.0, abs=1.5)


def test_fading_phase_is_continuous_when_speed_changes():
    f = RicianFading(0.0, 16, np.random.default_rng(5))
    c1 = f.advance(1.0, 50.0)
    c2 = f.advance(1.001, 200.0)
    assert c2 - c1 == pytest.approx(0.2)


def test_dropout_fraction_and_motion():
    """Fraction of time in dropout = r D / (1 + r D) within 0.02 over 2000 s; faster flight drops more."""
    rate, dur = 0.2, 0.5
    p = DropoutProcess(rate, 0.0, 0.0, dur, np.random.default_rng(6))
    t = np.arange(0.0, 2000.0, 0.033)
    frac = np.mean([p.dropped(x) for x in t])
    assert frac == pytest.approx(rate * dur / (1 + rate * dur), abs=0.02)
    slow = DropoutProcess(0.05, 0.1, 0.0, dur, np.random.default_rng(7))
    fast = DropoutProcess(0.05, 0.1, 0.0, dur, np.random.default_rng(7))
    assert np.mean([slow.dropped(x, 0.0) for x in t]) < np.mean([fast.dropped(x, 10.0) for x in t])
    assert not DropoutProcess(0.0, 0.0, 0.0, 1.0, np.random.default_rng(0)).dropped(5.0)
