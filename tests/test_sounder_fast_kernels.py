"""The fast receiver's numba kernels against plain-numpy references: random, edge and chunked inputs.

Tolerances: the kernels run in float32 (the references in float64); sums of ~4000 terms agree
to ~1e-5 relative, single filters to ~1e-6.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sounder import SounderConfig
from sounder._kernels_fast import (
    argmax_abs2, cic4_decimate, cic_decimate, deinterleave4, despread_period, early_late, fir_poly4, period_kernel,
    rotate_chips, shifted_products,
)
from sounder.rrc import rrc_taps
from sounder.rx_fast import LEAD, FastPeriodEngine, matched_filter_design, off_peak_weights

CFG = SounderConfig()


# ---- references ------------------------------------------------------------------------------
def ref_cic(x: np.ndarray, start: int, d1: int, cic: np.ndarray, n_out: int) -> np.ndarray:
    x = x.astype(np.complex128)
    return np.array([np.dot(cic, x[start + d1 * m: start + d1 * m + cic.size]) for m in range(n_out)])


def ref_fir(z: np.ndarray, g: np.ndarray, shift: int, n_out: int) -> np.ndarray:
    z = z.astype(np.complex128)
    return np.array([np.dot(g, z[4 * j + shift: 4 * j + shift + g.size]) for j in range(n_out)])


def ref_rotate(n: int, ph: complex, step: complex) -> np.ndarray:
    return ph * np.exp(1j * np.angle(step) * np.arange(n))


def ref_despread(y: np.ndarray, lead: int, n: int, chips: np.ndarray, weights: np.ndarray, rot: np.ndarray):
    d = y.astype(np.complex128) * rot
    s = chips.astype(np.float64)
    a = d[lead: lead + n]
    half = n // 2
    return {
        "c_m1": np.dot(s, d[lead - 1: lead - 1 + n]), "c0": np.dot(s, a), "c_p1": np.dot(s, d[lead + 1: lead + 1 + n]),
        "off": np.dot(weights, a), "pw": np.sum(np.abs(a) ** 2),
        "h1": np.dot(s[:half], a[:half]), "h2": np.dot(s[half:], a[half:]),
    }


def complex_x(rng: np.random.Generator, n: int) -> np.ndarray:
    return (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)


def planes_of(z: np.ndarray, n_rows: int) -> np.ndarray:
    planes = np.zeros((2, 4, n_rows), dtype=np.float32)
    deinterleave4(np.ascontiguousarray(z[: 4 * n_rows].astype(np.complex64)).view(np.float32), n_rows, planes)
    return planes


# ---- stage 1 -----------------------------------------------------------------------------------
@pytest.mark.parametrize("d1", [1, 2, 3, 4])
@pytest.mark.parametrize("start", [0, 5, 17])
def test_cic_matches_reference(rng, d1, start):
    x = complex_x(rng, 3000)
    box = np.ones(d1)
    cic = np.convolve(box, box)
    n_out = (x.size - start - cic.size) // d1
    zf = np.zeros(2 * n_out, dtype=np.float32)
    cic_decimate(x.view(np.float32), start, d1, cic.astype(np.float32), n_out, zf)
    np.testing.assert_allclose(zf.view(np.complex64), ref_cic(x, start, d1, cic, n_out), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("n_out", [0, 1, 2, 7, 513])
def test_cic4_equals_generic_and_reference(rng, n_out):
    x = complex_x(rng, 4 * n_out + 16)
    cic = np.array([1, 2, 3, 4, 3, 2, 1], dtype=np.float32)
    a = np.zeros(2 * n_out + 2, dtype=np.float32)
    b = np.zeros(2 * n_out + 2, dtype=np.float32)
    cic4_decimate(x.view(np.float32), 3, n_out, a)
    cic_decimate(x.view(np.float32), 3, 4, cic, n_out, b)
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-5)
    if n_out:
        np.testing.assert_allclose(a[: 2 * n_out].view(np.complex64), ref_cic(x, 3, 4, cic, n_out),
                                   rtol=1e-5, atol=1e-5)


def test_cic_chunked_equals_one_shot(rng):
    """Splitting the output range into windows (as the receiver does per period) changes nothing."""
    x = complex_x(rng, 8000)
    n_out = 1900
    whole = np.zeros(2 * n_out, dtype=np.float32)
    cic4_decimate(x.view(np.float32), 11, n_out, whole)
    parts = []
    for first, last in [(0, 1), (1, 700), (700, 1900)]:
        part = np.zeros(2 * (last - first), dtype=np.float32)
        cic4_decimate(x.view(np.float32), 11 + 4 * first, last - first, part)
        parts.append(part)
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_cic_propagates_nan(rng):
    x = complex_x(rng, 200)
    x[50] = np.nan
    zf = np.zeros(2 * 40, dtype=np.float32)
    cic4_decimate(x.view(np.float32), 0, 40, zf)
    z = zf.view(np.complex64)
    bad = ~np.isfinite(z)
    assert bad.any() and bad[(50 - 6) // 4 + 1: 50 // 4].all() and np.isfinite(z[:10]).all()


# ---- stage 2 -----------------------------------------------------------------------------------
def test_deinterleave(rng):
    z = complex_x(rng, 4 * 37)
    planes = planes_of(z, 37)
    np.testing.assert_array_equal(planes[0], z.real.reshape(37, 4).T)
    np.testing.assert_array_equal(planes[1], z.imag.reshape(37, 4).T)


@pytest.mark.parametrize("n_out", [1, 2, 255, 256, 257, 600])
@pytest.mark.parametrize("shift", [0, 1, 2, 3])
def test_fir_poly4_matches_reference(rng, n_out, shift):
    g = rng.standard_normal(44).astype(np.float32)
    g[-2:] = 0.0  # zero taps are skipped: still exact
    nq = g.size // 4
    n_rows = n_out + nq
    z = complex_x(rng, 4 * n_rows)
    planes = planes_of(z, n_rows)
    y_re = np.full(n_out, np.nan, dtype=np.float32)
    y_im = np.full(n_out, np.nan, dtype=np.float32)
    fir_poly4(planes, np.ascontiguousarray(g.reshape(-1, 4).T), shift, n_out, y_re, y_im)
    np.testing.assert_allclose(y_re + 1j * y_im, ref_fir(z, g, shift, n_out), rtol=1e-5, atol=2e-5)


def test_fir_chunked_equals_one_shot(rng):
    g = rng.standard_normal(44).astype(np.float32)
    g4 = np.ascontiguousarray(g.reshape(-1, 4).T)
    z = complex_x(rng, 4 * 1100)
    planes = planes_of(z, 1100)
    whole = (np.zeros(1000, dtype=np.float32), np.zeros(1000, dtype=np.float32))
    fir_poly4(planes, g4, 0, 1000, *whole)
    # the same outputs from planes that start 300 rows later
    later = planes_of(z[4 * 300:], 800)
    part = (np.zeros(700, dtype=np.float32), np.zeros(700, dtype=np.float32))
    fir_poly4(later, g4, 0, 700, *part)
    np.testing.assert_allclose(part[0], whole[0][300:], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(part[1], whole[1][300:], rtol=1e-6, atol=1e-5)


# ---- phasor and despreading ------------------------------------------------------------------------
@pytest.mark.parametrize("n", [0, 1, 63, 64, 65, 4099])
@pytest.mark.parametrize("angle", [0.0, 0.01, -2.5])
def test_rotate_chips_matches_reference(n, angle):
    ph = complex(math.cos(0.7), math.sin(0.7))
    rot_re = np.zeros(n, dtype=np.float32)
    rot_im = np.zeros(n, dtype=np.float32)
    rotate_chips(n, ph.real, ph.imag, math.cos(angle), math.sin(angle), rot_re, rot_im)
    np.testing.assert_allclose(rot_re + 1j * rot_im, ref_rotate(n, ph, complex(math.cos(angle), math.sin(angle))),
                               atol=2e-6)


def test_rotate_chips_chunked_equals_one_shot():
    angle = 0.123
    step = complex(math.cos(angle), math.sin(angle))
    whole = [np.zeros(1000, dtype=np.float32) for _ in range(2)]
    rotate_chips(1000, 1.0, 0.0, step.real, step.imag, *whole)
    ph = step ** 400
    part = [np.zeros(600, dtype=np.float32) for _ in range(2)]
    rotate_chips(600, ph.real, ph.imag, step.real, step.imag, *part)
    np.testing.assert_allclose(part[0] + 1j * part[1], (whole[0] + 1j * whole[1])[400:], atol=2e-6)


@pytest.mark.parametrize("n", [2, 3, 101, 4095])
def test_despread_matches_reference(rng, n):
    lead = 2
    chips = np.where(rng.random(n) < 0.5, -1, 1).astype(np.float32)
    weights = rng.integers(-40, 40, n).astype(np.float32)
    y = complex_x(rng, n + 2 * lead)
    rot = np.exp(1j * rng.uniform(-np.pi, np.pi, y.size))
    out = np.zeros(13, dtype=np.float32)
    d_re = np.zeros(y.size, dtype=np.float32)
    d_im = np.zeros(y.size, dtype=np.float32)
    despread_period(np.ascontiguousarray(y.real), np.ascontiguousarray(y.imag), lead, n, chips, weights,
                    rot.real.astype(np.float32), rot.imag.astype(np.float32), d_re, d_im, out)
    ref = ref_despread(y, lead, n, chips, weights, rot)
    o = out.astype(np.float64)
    scale = math.sqrt(n) * 40
    for key, got in [("c_m1", o[0] + 1j * o[1]), ("c0", o[2] + 1j * o[3]), ("c_p1", o[4] + 1j * o[5]),
                     ("off", o[6] + 1j * o[7]), ("h1", o[9] + 1j * o[10]), ("h2", o[11] + 1j * o[12])]:
        assert abs(got - ref[key]) < 1e-4 * scale, key
    assert o[8] == pytest.approx(ref["pw"], rel=1e-5)
    np.testing.assert_allclose(d_re + 1j * d_im, y * rot, atol=1e-5)


def test_early_late_matches_reference(rng):
    n, lead = 500, 2
    chips = np.where(rng.random(n) < 0.5, -1, 1).astype(np.float32)
    h = complex_x(rng, n + 2 * lead)
    rot = np.exp(1j * rng.uniform(-np.pi, np.pi, h.size))
    out = np.zeros(4, dtype=np.float32)
    early_late(np.ascontiguousarray(h.real), np.ascontiguousarray(h.imag), lead, n, chips,
               rot.real.astype(np.float32), rot.imag.astype(np.float32), out)
    d = h * rot
    late = np.dot(chips, d[lead: lead + n])
    early = np.dot(chips, d[lead - 1: lead - 1 + n])
    assert abs(out[0] + 1j * out[1] - late) < 1e-3 and abs(out[2] + 1j * out[3] - early) < 1e-3


# ---- acquisition ---------------------------------------------------------------------------------
def test_shifted_products_matches_reference(rng):
    n = 97
    spec = complex_x(rng, n)
    code = complex_x(rng, n)
    bins = np.array([0, 1, -1, 5, -40, 96, 97, 200, -200], dtype=np.int64)
    out = np.zeros((bins.size + 2, n), dtype=np.complex64)
    shifted_products(spec, code, bins, out)
    for b, row in zip(bins, out):
        np.testing.assert_allclose(row, np.roll(spec, -b) * code, rtol=1e-6)
    assert not out[bins.size:].any()  # rows past the bins untouched


def test_argmax_abs2(rng):
    corr = complex_x(rng, 5 * 31).reshape(5, 31)
    r, c, v = argmax_abs2(corr, 5)
    flat = int(np.argmax(np.abs(corr) ** 2))
    assert (r, c) == divmod(flat, 31) and v == pytest.approx(np.abs(corr).max() ** 2, rel=1e-6)
    r, c, _ = argmax_abs2(corr, 1)  # only the first row considered
    assert r == 0 and c == int(np.argmax(np.abs(corr[0])))


def test_off_peak_weights_brute_force(rng):
    chips = np.where(rng.random(4095) < 0.5, -1, 1)
    y = complex_x(rng, 4095).astype(np.complex128)
    corr = np.array([np.dot(chips, np.roll(y, -d)) for d in range(1998, 2998)])  # c(d) = sum s[j] y[j+d]
    w = off_peak_weights(chips)
    assert np.dot(w, y) == pytest.approx(corr.sum(), rel=1e-9)


# ---- the design and the fused period kernel ----------------------------------------------------------
def test_matched_filter_design_approximates_rrc():
    d = matched_filter_design(CFG)
    h = rrc_taps(1.0, CFG.sample_rate_hz, CFG.chip_rate_hz, CFG.rolloff, CFG.ntaps)
    target = np.zeros(d.span)
    target[d.offset: d.offset + h.size] = h
    rel = np.linalg.norm(d.h_eff - target) / np.linalg.norm(h)
    assert rel < 0.03  # 2.5 %: the cascade's SNR loss against the exact RRC is 0.003 dB
    assert d.kappa == pytest.approx(1.0, abs=1e-3)
    assert np.all(np.diff(d.disc_value) > 0)  # the discriminator is monotonic over +-0.75 chip


def test_period_kernel_equals_stage_by_stage(rng):
    """The fused kernel against the numpy references applied in turn."""
    d = matched_filter_design(CFG)
    eng = FastPeriodEngine(CFG, d)
    x = complex_x(rng, CFG.period_samples + eng.pre + eng.post + 64)
    cic = np.array([1, 2, 3, 4, 3, 2, 1], dtype=np.float64)
    z = ref_cic(x, 5, 4, cic, eng.n_z)
    y = ref_fir(z, d.g.astype(np.float64), 0, eng.n_y)
    h = ref_fir(z, d.g.astype(np.float64), 2, eng.n_y)
    angle = -0.05
    ph = complex(math.cos(0.3), math.sin(0.3))
    rot = ph * np.exp(1j * angle * np.arange(eng.n_y))
    out = np.zeros(13, dtype=np.float32)
    out_el = np.zeros(4, dtype=np.float32)
    period_kernel(x.view(np.float32), 5, True, 4, d.cic, d.g4, LEAD, eng.n, eng.chips, eng.weights,
                  ph.real, ph.imag, math.cos(angle), math.sin(angle), True, eng._zf, eng._planes, eng._y_re, eng._y_im,
                  eng._h_re, eng._h_im, eng._rot_re, eng._rot_im, eng.d_re, eng.d_im, out, out_el)
    np.testing.assert_allclose(eng._y_re + 1j * eng._y_im, y, rtol=1e-4, atol=1e-3)
    ref = ref_despread(y, LEAD, eng.n, eng.chips, eng.weights, rot)
    scale = float(np.sqrt(np.sum(np.abs(y) ** 2)))
    assert abs(out[2] + 1j * out[3] - ref["c0"]) < 1e-4 * scale
    assert abs(out[6] + 1j * out[7] - ref["off"]) < 1e-4 * scale * 40
    late = np.dot(eng.chips, (h * rot)[LEAD: LEAD + eng.n])
    assert abs(out_el[0] + 1j * out_el[1] - late) < 1e-4 * scale
    # without the early/late pass the rest is unchanged and out_el is NaN
    c0 = out[2] + 1j * out[3]
    period_kernel(x.view(np.float32), 5, True, 4, d.cic, d.g4, LEAD, eng.n, eng.chips, eng.weights,
                  ph.real, ph.imag, math.cos(angle), math.sin(angle), False, eng._zf, eng._planes, eng._y_re,
                  eng._y_im, eng._h_re, eng._h_im, eng._rot_re, eng._rot_im, eng.d_re, eng.d_im, out, out_el)
    assert out[2] + 1j * out[3] == c0 and np.isnan(out_el).all()
