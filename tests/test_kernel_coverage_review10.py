"""Kernel reference tests that review 10 found missing: random, edge and chunked inputs.

* ``sounder/_kernels_aerpaw.py``: ``sincos_kernel`` directly against ``np.sin``/``np.cos``;
  ``roll_measure_kernel``'s complex64 specialisation (the one production uses); edge inputs of
  ``costas_kernel``.
* ``sounder/_kernels_fast.py``: edge inputs of ``deinterleave4``, ``early_late`` and
  ``period_kernel``; chunked inputs of ``cic_decimate``, ``despread_period`` and ``early_late``.
* ``sounder/_kernels_convert.py``: ``sc16_to_fc32_kernel`` chunked.
* ``channel/_kernels*.py``: ``compose_gain_kernel`` and ``noise_sigma_kernel`` chunked,
  ``origin_tolerance_s`` (random, edge; chunked is meaningless for it).

"Chunked" for a kernel without state that is called once per period or per block means: the
kernel on pieces of its input equals the kernel on the whole (bit for bit where every output
element is computed by the same arithmetic whichever call computes it; within float32
rounding where pieces split a sum, the tolerance stated there).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from channel import _kernels as CK
from channel import _kernels_block as KB
from sounder import SounderConfig
from sounder._jit import JIT
from sounder._kernels_aerpaw import costas_kernel, roll_measure_kernel, sincos_kernel
from sounder._kernels_convert import sc16_to_fc32_kernel
from sounder._kernels_fast import cic4_decimate, cic_decimate, deinterleave4, despread_period, early_late, period_kernel
from sounder.convert import sc16_to_fc32
from sounder.rx_fast import LEAD, FastPeriodEngine, matched_filter_design

CFG = SounderConfig()
TWO_PI32 = np.float32(2 * math.pi)


def complex_x(rng: np.random.Generator, n: int) -> np.ndarray:
    return (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)


def pm1(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.where(rng.random(n) < 0.5, -1, 1).astype(np.float32)


# ---- sincos_kernel -------------------------------------------------------------------------------
SINCOS_BOUND = 2e-7  # the kernel's documented |error| for |phase| <= 4*pi (measured: 2.7e-9)


@njit(**JIT)
def _sincos_in_fastmath_loop(x, s, c):
    # as fll_rrc_decimate_kernel calls it: inlined into a fastmath loop
    for i in range(x.size):
        s[i], c[i] = sincos_kernel(x[i])


def ref_sincos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.sin(x), np.cos(x)


def _sincos_both_ways(x: np.ndarray):
    direct = np.array([sincos_kernel(float(v)) for v in x]).reshape(-1, 2)
    s, c = np.empty_like(x), np.empty_like(x)
    _sincos_in_fastmath_loop(x, s, c)
    return (direct[:, 0], direct[:, 1]), (s, c)


def test_sincos_kernel_random_over_4pi(rng):
    x = np.concatenate([rng.uniform(-4 * np.pi, 4 * np.pi, 20000), np.linspace(-4 * np.pi, 4 * np.pi, 20001)])
    want_s, want_c = ref_sincos(x)
    for s, c in _sincos_both_ways(x):
        assert np.abs(s - want_s).max() < SINCOS_BOUND
        assert np.abs(c - want_c).max() < SINCOS_BOUND


def test_sincos_kernel_quadrant_edges():
    """Where the reduction switches quadrant (odd multiples of pi/4, |r| = pi/4, the polynomials'
    worst point) and at the multiples of pi/2 (where sin or cos is 0: an absolute bound), with the
    neighbouring doubles and 1e-9 either side, up to the documented +-4*pi, both ends included."""
    k = np.arange(-16, 17)
    edges = k * (np.pi / 4)
    x = np.concatenate([edges, np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf), edges + 1e-9,
                        edges - 1e-9, [4 * np.pi, -4 * np.pi, np.nextafter(4 * np.pi, 0), 0.0, -0.0, 5e-324]])
    want_s, want_c = ref_sincos(x)
    for s, c in _sincos_both_ways(x):
        assert np.abs(s - want_s).max() < SINCOS_BOUND
        assert np.abs(c - want_c).max() < SINCOS_BOUND
        assert np.abs(s ** 2 + c ** 2 - 1).max() < 2 * SINCOS_BOUND


def test_sincos_kernel_nco_arguments(rng):
    """The arguments the FLL's NCO passes: a wrapped float32 phase (|phase| <= 2*pi) plus the loop
    frequency (|freq| <= max_freq = 2*2*pi/sps), and the float32 phases themselves."""
    phase = rng.uniform(-1, 1, 20000).astype(np.float32) * TWO_PI32
    freq = rng.uniform(-1, 1, 20000).astype(np.float32) * np.float32(2 * 2 * math.pi / CFG.sps)
    x = np.concatenate([phase.astype(np.float64) + freq.astype(np.float64), phase.astype(np.float64),
                        [float(TWO_PI32), -float(TWO_PI32), float(TWO_PI32) + 2 * 2 * math.pi / CFG.sps]])
    want_s, want_c = ref_sincos(x)
    for s, c in _sincos_both_ways(x):
        assert np.abs(s - want_s).max() < SINCOS_BOUND
        assert np.abs(c - want_c).max() < SINCOS_BOUND


def test_sincos_kernel_nan_is_nan():
    (s, c), (s2, c2) = _sincos_both_ways(np.array([np.nan]))
    assert np.isnan([s[0], c[0], s2[0], c2[0]]).all()


# ---- roll_measure_kernel: the complex64 specialisation --------------------------------------------
def ref_roll_measure(v: np.ndarray, lo: int = 2000, hi: int = 3000):
    """AERPAW's formulas in float64 on the same values: roll the first largest magnitude to index
    2, ``|c[1]+c[2]+c[3]|``, ``|mean(c[lo:hi])|``, ``mean(|c[lo:hi]|^2)``."""
    v = v.astype(np.complex128)
    arg = int(np.argmax(np.abs(v)))
    c = np.roll(v, 2 - arg)
    return arg, abs(c[1] + c[2] + c[3]), abs(np.mean(c[lo:hi])), float(np.mean(np.abs(c[lo:hi]) ** 2))


# float32 inputs: the three-term peak sum is complex64 (rel. 1.2e-7 per addition), the window sums
# accumulate in float64 from float32 products (rel. 6e-8 each): 1e-6 relative covers both
C64_RTOL = 1e-6


@pytest.mark.parametrize("peak_at", [0, 1, 2, 3, 1999, 2500, 4093, 4094])
def test_roll_measure_complex64_matches_reference(rng, peak_at):
    v = complex_x(rng, 4095)
    v[peak_at] = 500 + 200j  # peaks at the edges exercise the circular roll
    got = roll_measure_kernel(v, 2000, 3000)
    ref = ref_roll_measure(v)
    assert got[0] == ref[0] == peak_at
    np.testing.assert_allclose(got[1:], ref[1:], rtol=C64_RTOL)
    # the complex128 specialisation on the same values agrees too
    np.testing.assert_allclose(got[1:], roll_measure_kernel(v.astype(np.complex128), 2000, 3000)[1:], rtol=C64_RTOL)


@pytest.mark.parametrize("lo,hi", [(0, 4095), (4000, 4095), (0, 1), (2000, 2001)])
def test_roll_measure_complex64_other_windows(rng, lo, hi):
    v = complex_x(rng, 4095) * np.complex64(1e3)  # production magnitudes (correlations of 4095 chips)
    got = roll_measure_kernel(v, lo, hi)
    ref = ref_roll_measure(v, lo, hi)
    assert got[0] == ref[0]
    np.testing.assert_allclose(got[1:], ref[1:], rtol=C64_RTOL)


def test_roll_measure_complex64_edges():
    """Ties (the first maximum, as numpy.argmax), all zeros, and all NaN (what an overflowed
    period's inverse FFT gives: the formulas read NaN and the peak index 0, as numpy.argmax)."""
    v = np.zeros(4095, np.complex64)
    v[[10, 20]] = 3.0
    v[30] = 3j  # same magnitude, another phase
    assert roll_measure_kernel(v, 2000, 3000)[0] == 10 == ref_roll_measure(v)[0]
    zeros = np.zeros(4095, np.complex64)
    assert roll_measure_kernel(zeros, 2000, 3000) == (0, 0.0, 0.0, 0.0) == ref_roll_measure(zeros)
    nan = np.full(4095, complex(np.nan, np.nan), np.complex64)
    got = roll_measure_kernel(nan, 2000, 3000)
    with np.errstate(invalid="ignore"):
        ref = ref_roll_measure(nan)
    assert got[0] == ref[0] == 0 and np.isnan(got[1:]).all() and np.isnan(ref[1:]).all()


# ---- costas_kernel: edge inputs ---------------------------------------------------------------------
def ref_costas(x: np.ndarray, alpha, beta, fmax, fmin, phase=0.0, freq=0.0):
    """GNU Radio's costas_loop_cc (order 2) in float32 scalars: derotate by exp(-j phase),
    error ``re*im`` clipped to +-1 (a non-finite error, from an overflowed or NaN sample, is no
    correction), then freq += beta*e, phase += freq + alpha*e, wrap to +-2pi, limit freq."""
    f32 = np.float32
    phase, freq, alpha, beta, fmax, fmin = (f32(v) for v in (phase, freq, alpha, beta, fmax, fmin))
    out = np.empty(x.size, np.complex64)
    freqs = np.empty(x.size, np.float32)
    with np.errstate(invalid="ignore", over="ignore"):
        for i in range(x.size):
            c, s = f32(math.cos(phase)), -f32(math.sin(phase))
            xr, xi = f32(x[i].real), f32(x[i].imag)
            o_re, o_im = f32(xr * c - xi * s), f32(xr * s + xi * c)
            out[i] = complex(o_re, o_im)
            err = f32(o_re * o_im)
            err = f32(min(max(err, -1.0), 1.0)) if np.isfinite(err) else f32(0.0)
            freq = f32(freq + beta * err)
            phase = f32(phase + freq + alpha * err)
            while phase > TWO_PI32:
                phase = f32(phase - TWO_PI32)
            while phase < -TWO_PI32:
                phase = f32(phase + TWO_PI32)
            freq = f32(min(max(freq, fmin), fmax))
            freqs[i] = freq
    return out, freqs, phase, freq


def _costas(x, alpha, beta, fmax, fmin, phase=0.0, freq=0.0):
    loop = np.array([phase, freq, alpha, beta, fmax, fmin], np.float32)
    out = np.full(x.size, np.nan, np.complex64)
    freqs = np.full(x.size, np.nan, np.float32)
    costas_kernel(np.ascontiguousarray(x, np.complex64), loop, out, freqs)
    return out, freqs, loop


def test_costas_empty_and_zero_input():
    out, freqs, loop = _costas(np.zeros(0, np.complex64), 0.1, 0.01, 1.0, -1.0, 0.5, 0.02)
    assert out.size == 0 and loop[0] == np.float32(0.5) and loop[1] == np.float32(0.02)  # state untouched
    x = np.zeros(300, np.complex64)
    out, freqs, loop = _costas(x, 0.1, 0.01, 1.0, -1.0, 0.0, 0.03)
    ref_out, ref_freqs, phase, freq = ref_costas(x, 0.1, 0.01, 1.0, -1.0, 0.0, 0.03)
    assert np.all(out == 0) and np.all(freqs == np.float32(0.03))  # no error: the NCO just turns
    assert loop[1] == freq and abs(loop[0] - phase) < 1e-4 and abs(loop[0]) <= TWO_PI32


def test_costas_single_sample_and_phase_wrap(rng):
    """One sample; and a loop turning fast for long (the phase wraps ~300 times, stays within
    +-2pi, and follows the reference). Kernel and reference round differently in the last bit
    (the kernel may fuse multiply-adds); a loop pulling in slowly from far away amplifies that
    (measured: 3e-3 with gains 0.05/0.01), one that locks within ~350 samples does not (measured
    1e-5 with 0.1/0.02): 1e-4 absolute."""
    x = np.array([0.3 - 0.8j], np.complex64)
    out, freqs, loop = _costas(x, 0.2, 0.05, 1.0, -1.0, 1.0, 0.0)
    ref_out, ref_freqs, phase, freq = ref_costas(x, 0.2, 0.05, 1.0, -1.0, 1.0, 0.0)
    np.testing.assert_allclose(out, ref_out, atol=1e-6)
    assert freqs[0] == pytest.approx(ref_freqs[0], abs=1e-7) and loop[0] == pytest.approx(phase, abs=1e-6)
    bits = rng.integers(0, 2, 5000) * 2 - 1
    x = (bits * np.exp(1j * 0.4 * np.arange(5000))).astype(np.complex64)
    out, freqs, loop = _costas(x, 0.1, 0.02, 1.0, -1.0)
    ref_out, ref_freqs, phase, freq = ref_costas(x, 0.1, 0.02, 1.0, -1.0)
    assert abs(loop[1] - 0.4) < 1e-3  # tracked 0.4 rad/sample: ~320 wraps
    assert abs(loop[0]) <= TWO_PI32
    np.testing.assert_allclose(out, ref_out, atol=1e-4)
    np.testing.assert_allclose(freqs, ref_freqs, atol=1e-5)


def test_costas_frequency_limit(rng):
    """An offset beyond max_freq: the loop frequency is held at the limit (either sign), exactly."""
    bits = rng.integers(0, 2, 3000) * 2 - 1
    for sign in (1, -1):
        x = (bits * np.exp(sign * 1j * 0.05 * np.arange(3000))).astype(np.complex64)
        out, freqs, loop = _costas(x, 0.1, 0.02, 0.01, -0.01)
        ref_out, ref_freqs, phase, freq = ref_costas(x, 0.1, 0.02, 0.01, -0.01)
        assert loop[1] == np.float32(sign * 0.01) == freq
        assert np.all(np.abs(freqs) <= np.float32(0.01))
        np.testing.assert_allclose(freqs[:200], ref_freqs[:200], atol=1e-6)


@pytest.mark.parametrize("bad", [complex(np.nan, 0.0), complex(0.0, np.nan), complex(np.inf, 1.0),
                                 complex(3e38, 3e38)])
def test_costas_non_finite_sample_does_not_steer(rng, bad):
    """A NaN, infinite or overflowing sample: its output is non-finite (seen, not hidden) but its
    error is no correction, so the loop and every other output are those of the reference."""
    bits = rng.integers(0, 2, 800) * 2 - 1
    x = (bits * np.exp(1j * (0.3 + 0.01 * np.arange(800)))).astype(np.complex64)
    x[400] = bad
    out, freqs, loop = _costas(x, 0.1, 0.01, 1.0, -1.0)
    ref_out, ref_freqs, phase, freq = ref_costas(x, 0.1, 0.01, 1.0, -1.0)
    assert not np.isfinite(out[400])
    good = np.arange(800) != 400
    assert np.isfinite(out[good]).all() and np.isfinite(freqs).all() and np.isfinite(loop).all()
    np.testing.assert_allclose(out[good], ref_out[good], atol=1e-4)
    assert freqs[400] == freqs[399]  # no correction at the bad sample
    assert loop[1] == pytest.approx(freq, abs=1e-5)


# ---- deinterleave4: edge inputs ---------------------------------------------------------------------
def ref_deinterleave4(zf: np.ndarray, n_rows: int) -> np.ndarray:
    """``planes[c, p, r] = zf[8 r + 2 p + c]`` (c: 0 real, 1 imaginary)."""
    return zf[: 8 * n_rows].reshape(n_rows, 4, 2).transpose(2, 1, 0)


@pytest.mark.parametrize("n_rows", [0, 1, 2, 37])
def test_deinterleave4_edges(rng, n_rows):
    """No rows, one row; a longer input (its tail is ignored) into wider planes (the columns past
    n_rows untouched); NaN, infinities, -0.0 and subnormals copied bit for bit."""
    zf = rng.standard_normal(8 * n_rows + 13).astype(np.float32)
    special = np.array([np.nan, np.inf, -np.inf, -0.0, 1e-45, -3.4e38], np.float32)
    zf[: min(special.size, 8 * n_rows)] = special[: 8 * n_rows]
    planes = np.full((2, 4, n_rows + 3), 7.0, np.float32)
    deinterleave4(zf, n_rows, planes)
    np.testing.assert_array_equal(planes[..., :n_rows].view(np.uint32),
                                  np.ascontiguousarray(ref_deinterleave4(zf, n_rows)).view(np.uint32))
    assert np.all(planes[..., n_rows:] == 7.0)


def test_deinterleave4_pieces_equal_whole(rng):
    """No state, one call per period: rows converted in pieces equal the rows of one call."""
    zf = rng.standard_normal(8 * 100).astype(np.float32)
    whole = np.zeros((2, 4, 100), np.float32)
    deinterleave4(zf, 100, whole)
    for r0, r1 in ((0, 1), (1, 50), (50, 100)):
        part = np.zeros((2, 4, r1 - r0), np.float32)
        deinterleave4(zf[8 * r0: 8 * r1], r1 - r0, part)
        np.testing.assert_array_equal(part, whole[..., r0:r1])


# ---- early_late: edge and chunked inputs ------------------------------------------------------------
def ref_early_late(h: np.ndarray, lead: int, n: int, chips: np.ndarray, rot: np.ndarray):
    """``late = sum_i s[i] h[lead+i] rot[lead+i]``, ``early = sum_i s[i] h[lead+i-1] rot[lead+i-1]``."""
    with np.errstate(invalid="ignore"):
        d = h.astype(np.complex128) * rot.astype(np.complex128)
        s = chips.astype(np.float64)
        return np.dot(s, d[lead: lead + n]), np.dot(s, d[lead - 1: lead - 1 + n])


def _early_late(h, lead, n, chips, rot):
    out = np.full(4, np.nan, np.float32)
    early_late(np.ascontiguousarray(h.real), np.ascontiguousarray(h.imag), lead, n, chips,
               np.ascontiguousarray(rot.real), np.ascontiguousarray(rot.imag), out)
    return complex(out[0], out[1]), complex(out[2], out[3])


def _rot(rng, n):
    return np.exp(1j * rng.uniform(-np.pi, np.pi, n)).astype(np.complex64)


@pytest.mark.parametrize("n,lead", [(1, 1), (2, 1), (1, 3), (7, 2), (4095, 1)])
def test_early_late_small_and_leads(rng, n, lead):
    """The smallest period (one chip), the smallest lead (1: early reads h[0]) and a wider one;
    float32 sums of n terms of magnitude ~1: within 1e-6 * (n + 1) absolute."""
    h = complex_x(rng, n + 2 * lead)
    rot = _rot(rng, h.size)
    chips = pm1(rng, n)
    late, early = _early_late(h, lead, n, chips, rot)
    ref_late, ref_early = ref_early_late(h, lead, n, chips, rot)
    assert abs(late - ref_late) < 1e-6 * (n + 1) * 4 and abs(early - ref_early) < 1e-6 * (n + 1) * 4


def test_early_late_zero_and_non_finite(rng):
    """Zero input gives exactly zero; a NaN at h[lead-1] spoils only the early sum, one at
    h[lead+n-1] only the late one, one at h[lead] both, and one past the period neither."""
    n, lead = 50, 2
    chips = pm1(rng, n)
    rot = _rot(rng, n + 2 * lead)
    assert _early_late(np.zeros(n + 2 * lead, np.complex64), lead, n, chips, rot) == (0j, 0j)
    for where, late_ok, early_ok in ((lead - 1, True, False), (lead + n - 1, False, True), (lead, False, False),
                                     (lead + n, True, True), (0, True, True)):
        h = complex_x(rng, n + 2 * lead)
        h[where] = complex(np.nan, 0.0)
        late, early = _early_late(h, lead, n, chips, rot)
        ref_late, ref_early = ref_early_late(h, lead, n, chips, rot)
        assert np.isfinite(late) == late_ok == np.isfinite(ref_late), where
        assert np.isfinite(early) == early_ok == np.isfinite(ref_early), where
        if late_ok:
            assert abs(late - ref_late) < 1e-4
        if early_ok:
            assert abs(early - ref_early) < 1e-4


def test_early_late_pieces_add_up(rng):
    """No state (one call per period), so "chunked" means: the chip range split in pieces, each
    piece a call on its own window, sums to the whole (float32 sums of ~4000 unit terms, the
    pieces summing in another order: within 1e-3 absolute, ~1e-6 of the terms' sum of squares)."""
    n, lead = 4095, 2
    h = complex_x(rng, n + 2 * lead)
    rot = _rot(rng, h.size)
    chips = pm1(rng, n)
    whole = np.array(_early_late(h, lead, n, chips, rot))
    total = np.zeros(2, complex)
    for a, b in ((0, 1), (1, 2047), (2047, 4095)):
        total += _early_late(h[a: b + 2 * lead], lead, b - a, chips[a:b], rot[a: b + 2 * lead])
    assert np.abs(total - whole).max() < 1e-3
    assert np.abs(whole - np.array(ref_early_late(h, lead, n, chips, rot))).max() < 1e-3


# ---- despread_period: chunked -------------------------------------------------------------------------
def _despread(y, lead, n, chips, weights, rot):
    out = np.full(13, np.nan, np.float32)
    d_re = np.full(y.size, np.nan, np.float32)
    d_im = np.full(y.size, np.nan, np.float32)
    despread_period(np.ascontiguousarray(y.real), np.ascontiguousarray(y.imag), lead, n, chips, weights,
                    np.ascontiguousarray(rot.real), np.ascontiguousarray(rot.imag), d_re, d_im, out)
    o = out.astype(np.float64)
    sums = [complex(o[i], o[i + 1]) for i in (0, 2, 4, 6)] + [complex(o[8])] + [complex(o[i], o[i + 1])
                                                                              for i in (9, 11)]
    return sums, o[8], d_re, d_im


def test_despread_period_pieces_add_up(rng):
    """No state (one call per period): the period split at n // 2 gives, per piece, the whole's
    half-period sums c0(first half), c0(second half) as the pieces' c(0); c(-1), c(+1), the
    off-peak sum and the power add up; the derotated samples are the same bits. Tolerance:
    float32 sums of ~4000 terms of magnitude <= 40 (the weights), another summation order:
    2e-6 relative to the sum of the terms' magnitudes."""
    n, lead = 4095, 2
    y = complex_x(rng, n + 2 * lead)
    rot = _rot(rng, y.size)
    chips = pm1(rng, n)
    weights = rng.integers(-40, 40, n).astype(np.float32)
    whole, pw, d_re, d_im = _despread(y, lead, n, chips, weights, rot)
    c_m1, c0, c_p1, off, _, h1, h2 = whole
    half = n // 2
    p1, pw1, d1_re, d1_im = _despread(y[: half + 2 * lead], lead, half, chips[:half], weights[:half],
                                      rot[: half + 2 * lead])
    p2, pw2, d2_re, d2_im = _despread(y[half:], lead, n - half, chips[half:], weights[half:], rot[half:])
    scale = float(np.sum(np.abs(y)))
    assert abs(p1[1] - h1) < 2e-6 * scale and abs(p2[1] - h2) < 2e-6 * scale
    assert abs(p1[1] + p2[1] - c0) < 2e-6 * scale
    assert abs(p1[0] + p2[0] - c_m1) < 2e-6 * scale and abs(p1[2] + p2[2] - c_p1) < 2e-6 * scale
    assert abs(p1[3] + p2[3] - off) < 2e-6 * scale * 40
    assert pw1 + pw2 == pytest.approx(pw, rel=2e-6)
    np.testing.assert_array_equal(d1_re, d_re[: half + 2 * lead])
    np.testing.assert_array_equal(d2_im, d_im[half:])


# ---- period_kernel: edge inputs ------------------------------------------------------------------------
DESIGN = matched_filter_design(CFG)
ENG = FastPeriodEngine(CFG, DESIGN)


def _period(x, start, fast_cic=True, with_el=True, cic=None, angle=-0.02, ph=complex(1.0, 0.0)):
    e = ENG
    out = np.full(13, np.nan, np.float32)
    out_el = np.full(4, np.nan, np.float32)
    cic = DESIGN.cic if cic is None else cic
    with np.errstate(invalid="ignore", over="ignore"):
        period_kernel(np.ascontiguousarray(x).view(np.float32), start, fast_cic, 4, cic, DESIGN.g4, LEAD, e.n,
                      e.chips, e.weights, ph.real, ph.imag, math.cos(angle), math.sin(angle), with_el, e._zf,
                      e._planes, e._y_re, e._y_im, e._h_re, e._h_im, e._rot_re, e._rot_im, e.d_re, e.d_im, out,
                      out_el)
    return out.copy(), out_el.copy(), e.d_re.copy(), e.d_im.copy()


def _window_size():
    return ENG.pre + ENG.post  # input samples one period reads


def test_period_kernel_zero_input_is_exactly_zero():
    x = np.zeros(_window_size() + 10, np.complex64)
    for with_el in (True, False):
        out, out_el, d_re, d_im = _period(x, 3, with_el=with_el)
        assert np.all(out == 0) and np.all(d_re == 0) and np.all(d_im == 0)
        assert np.all(out_el == 0) if with_el else np.isnan(out_el).all()


def test_period_kernel_generic_cic_equals_fast_path(rng):
    """``fast_cic=False`` with the same taps (the generic stage 1) gives the fast path's sums
    within float32 rounding (sums of the same products in another order: 1e-5 relative to the
    period's scale)."""
    x = complex_x(rng, _window_size() + 40)
    fast = _period(x, 17, fast_cic=True)
    generic = _period(x, 17, fast_cic=False)
    scale = float(np.sqrt(np.sum(fast[2].astype(np.float64) ** 2 + fast[3].astype(np.float64) ** 2)))
    for a, b in zip(fast, generic):
        assert np.abs(a.astype(np.float64) - b).max() < 1e-5 * scale * 40


def ref_period_reach(q: int, n: int = ENG.n, lead: int = LEAD) -> np.ndarray:
    """Which of the 17 outputs (``out[0:13]``, ``out_el[0:4]``) one non-finite input sample at
    offset *q* from the window start reaches: through stage 1 (``z[m]`` reads ``x[4m .. 4m+6]``),
    stage 2's nonzero taps (``y[j]`` reads ``z[4j + i]``, ``h[j]`` reads ``z[4j + 2 + i]``) and
    the sums (c(-1) reads ``y[lead-1 .. lead+n-2]``, c(0), the off-peak sum and the power
    ``y[lead .. lead+n-1]``, the halves split that at n // 2, c(+1) ``y[lead+1 ..]``; late
    ``h[lead ..]``, early ``h[lead-1 ..]``)."""
    n_z = 4 * ENG.n_rows
    m = np.arange(n_z)
    z_bad = ((4 * m <= q) & (q <= 4 * m + DESIGN.cic.size - 1)).astype(np.int64)
    reads = np.correlate(z_bad, (DESIGN.g != 0).astype(np.int64), "valid") > 0  # reads[k]: z[k + i], g[i] != 0
    j = np.arange(ENG.n_y)
    y_bad, h_bad = reads[4 * j], reads[4 * j + 2]
    on = slice(lead, lead + n)
    first, second = slice(lead, lead + n // 2), slice(lead + n // 2, lead + n)
    groups = [y_bad[lead - 1: lead - 1 + n].any(), y_bad[on].any(), y_bad[lead + 1: lead + 1 + n].any(),
              y_bad[on].any()]
    reach = np.repeat(groups, 2).tolist() + [y_bad[on].any()] + [y_bad[first].any()] * 2 + [y_bad[second].any()] * 2
    return np.array(reach + [h_bad[on].any()] * 2 + [h_bad[lead - 1: lead - 1 + n].any()] * 2)


def test_period_kernel_non_finite_samples(rng):
    """A NaN at chosen places of the window reaches exactly the outputs the reference says: the
    middle (all), the first 16 samples read (only the spare chip-rate sample d[0]: no output),
    the first samples of chip 1's filter (c(-1) alone, then with the early sum), the boundary
    of the half-period sums, the end of the window (the last sample read feeds only stage 1's
    spare row: no output); and one just outside the window changes nothing (the same bits)."""
    size = _window_size()
    x = complex_x(rng, size + 200)
    start = 100
    clean = _period(x, start)
    boundary = 16 * (ENG.n // 2 + LEAD)  # where the half-period sums meet
    offsets = [size // 2, *range(0, 40), *range(boundary - 50, boundary + 10), *range(size - 90, size)]
    for q in offsets:
        bad = x.copy()
        bad[start + q] = complex(np.nan, np.nan)
        out, out_el, d_re, d_im = _period(bad, start)
        got = ~np.isfinite(np.concatenate([out, out_el]))
        np.testing.assert_array_equal(got, ref_period_reach(q), err_msg=f"offset {q}")
        if q < 16:
            assert not np.isfinite(d_re[0]) and np.isfinite(d_re[1:]).all()
    for where in (start - 1, start + size):
        bad = x.copy()
        bad[where] = complex(np.nan, np.nan)
        for a, b in zip(_period(bad, start), clean):
            np.testing.assert_array_equal(a, b, err_msg=str(where))


def test_period_kernel_buffer_position_does_not_matter(rng):
    """No state, one call per period: the same window read from a different buffer (another
    slice of the stream) gives the same bits."""
    x = complex_x(rng, 3 * _window_size())
    one = _period(x, 5000)
    two = _period(np.ascontiguousarray(x[4000:]), 1000)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)


# ---- sc16_to_fc32_kernel and cic_decimate: chunked ------------------------------------------------------
def test_sc16_to_fc32_kernel_chunked_equals_one_shot(rng):
    """Pieces (empty, single-sample, odd) of the stream convert to the bits of the whole, by the
    kernel and by the wrapper (flat interleaved input included); and equal the reference."""
    iq = rng.integers(-32768, 32768, size=(5001, 2)).astype(np.int16)
    iq[:3] = [[-32768, 32767], [0, 0], [32767, -32768]]
    scale = 1.0 / 32767
    whole = np.empty(iq.shape[0], np.complex64)
    sc16_to_fc32_kernel(iq, scale, whole)
    ref = ((iq[:, 0].astype(np.float64) + 1j * iq[:, 1]) / 32767).astype(np.complex64)
    np.testing.assert_allclose(whole, ref, rtol=0, atol=2e-7)
    parts = []
    for part in np.split(iq, [0, 1, 2, 100, 2501, 5000]):
        out = np.empty(part.shape[0], np.complex64)
        sc16_to_fc32_kernel(np.ascontiguousarray(part), scale, out)
        parts.append(out)
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    flat = iq.reshape(-1)
    np.testing.assert_array_equal(np.concatenate([sc16_to_fc32(p) for p in np.split(flat, [0, 2, 202, 5000])]),
                                  whole)


@pytest.mark.parametrize("d1", [1, 2, 3, 5])
@pytest.mark.parametrize("taps", ["triangle", "random"])
def test_cic_decimate_chunked_equals_one_shot(rng, d1, taps):
    """The generic stage 1: the output range in windows (as the receiver runs it per period, from
    ``start + d1 * first``) gives the bits of one call."""
    box = np.ones(d1)
    cic = (np.convolve(box, box) if taps == "triangle" else rng.standard_normal(2 * d1 + 1)).astype(np.float32)
    x = complex_x(rng, 6000)
    n_out = (x.size - 11 - cic.size) // d1
    whole = np.zeros(2 * n_out, np.float32)
    cic_decimate(x.view(np.float32), 11, d1, cic, n_out, whole)
    parts = []
    for first, last in ((0, 1), (1, 2), (2, 700), (700, 700), (700, n_out)):
        part = np.zeros(2 * (last - first), np.float32)
        cic_decimate(x.view(np.float32), 11 + d1 * first, d1, cic, last - first, part)
        parts.append(part)
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    if d1 == 4 and taps == "triangle":  # and the unrolled kernel agrees with the generic one
        fast = np.zeros(2 * n_out, np.float32)
        cic4_decimate(x.view(np.float32), 11, n_out, fast)
        np.testing.assert_allclose(fast, whole, rtol=1e-6, atol=1e-5)


# ---- channel: compose_gain_kernel and noise_sigma_kernel chunked, origin_tolerance_s -----------------------
def _compose(amp, los, idx, f_idx, f_cyc, cos_a, ph):
    re, im = np.full(amp.size, np.nan), np.full(amp.size, np.nan)
    CK.compose_gain_kernel(amp, los, idx, f_idx, f_cyc, cos_a, ph, 0.95, 0.08, re, im)
    return re + 1j * im


def ref_compose(amp_db, los_cycles, idx, f_idx, f_cycles, cos_angles, phases, los_amp=0.95, diffuse_amp=0.08):
    g = 10.0 ** (amp_db / 20.0) * np.exp(2j * np.pi * los_cycles)
    if f_idx.size:
        h = los_amp + diffuse_amp * np.exp(1j * (2 * np.pi * f_cycles[:, None] * cos_angles + phases)).sum(axis=1)
        hh = np.full(idx.size, h[0]) if f_idx.size == 1 else np.interp(idx, f_idx, h.real) + 1j * np.interp(
            idx, f_idx, h.imag)
        g = g * hh
    return g


def test_compose_gain_kernel_chunked_equals_one_shot(rng):
    """A block's gain grid in pieces: with the block's fading nodes, and with only the nodes that
    span each piece (how consecutive blocks see them), the bits of one call; and the reference
    (1e-9 relative, as in test_channel_kernels)."""
    n_points = 513
    idx = np.arange(n_points) * 256.0
    amp = rng.uniform(-80.0, 20.0, n_points)
    los = np.cumsum(rng.uniform(0.0, 0.3, n_points)) + 5.0
    f_idx = np.arange(0, 513 * 256, 1024.0)
    f_idx[-1] = idx[-1]
    f_cyc = np.sort(rng.uniform(0.0, 40.0, f_idx.size))
    cos_a, ph = np.cos(rng.uniform(0, 2 * np.pi, 16)), rng.uniform(0, 2 * np.pi, 16)
    whole = _compose(amp, los, idx, f_idx, f_cyc, cos_a, ph)
    want = ref_compose(amp, los, idx, f_idx, f_cyc, cos_a, ph)
    np.testing.assert_allclose(whole, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    cuts = [(0, 1), (1, 5), (5, 257), (257, 513)]
    same_nodes = [_compose(amp[a:b], los[a:b], idx[a:b], f_idx, f_cyc, cos_a, ph) for a, b in cuts]
    np.testing.assert_array_equal(np.concatenate(same_nodes), whole)
    own = []
    for a, b in cuts:
        lo = max(int(np.searchsorted(f_idx, idx[a], "right")) - 1, 0)
        hi = min(int(np.searchsorted(f_idx, idx[b - 1], "left")), f_idx.size - 1)
        hi = max(hi, lo + 1)
        own.append(_compose(amp[a:b], los[a:b], idx[a:b], f_idx[lo: hi + 1], f_cyc[lo: hi + 1], cos_a, ph))
    np.testing.assert_array_equal(np.concatenate(own), whole)


def ref_noise_sigma(counter0, n_seg, step, fs, period_s, jitter, noise_db, origin_s=0.0):
    """Segment s at stream time ``origin_s + (counter0 + s step) / fs``; its sounder period's
    jitter (table wrapped) added to the noise level; sigma per real component."""
    t = origin_s + (float(counter0) + np.arange(n_seg) * step) / fs
    jit = jitter[np.floor(t / period_s).astype(np.int64) % jitter.size] if jitter.size else 0.0
    return np.sqrt(10.0 ** ((noise_db + jit) / 10.0) / 2.0)


@pytest.mark.parametrize("origin_s", [0.0, 12.345678, 1.7e9 + 0.0123, -40.0])
@pytest.mark.parametrize("table", [0, 1, 64])
def test_noise_sigma_kernel_chunked_and_origin(rng, origin_s, table):
    """Segments computed block by block (the counter advanced by each block's samples) equal one
    call bit for bit; the stream-time origin (UNIX time, negative) picks the period as the
    reference does (within 1e-12: only libm's last bit; the jitter's 6 dB spread would show a
    wrong period)."""
    jitter = rng.normal(0.0, 6.0, table)
    step, fs, period_s = 256, 2e6, 0.03276
    # segment 256 (the start of a piece) begins 2 samples after a sounder-period boundary, so a
    # piece placed a few samples early reads the other period's jitter
    k = math.floor((origin_s + 1e3) / period_s)
    counter0 = math.ceil((k * period_s - origin_s) * fs) + 2 - 256 * step
    n_seg = 3000  # 0.38 s: crosses many sounder periods
    whole = np.empty(n_seg)
    CK.noise_sigma_kernel(float(counter0), step, fs, period_s, jitter, -95.0, whole, origin_s)
    np.testing.assert_allclose(whole, ref_noise_sigma(counter0, n_seg, step, fs, period_s, jitter, -95.0, origin_s),
                               rtol=1e-12)
    if table > 1:
        assert whole[255] != whole[256]  # the boundary lies between them
    parts = []
    for a, b in ((0, 1), (1, 1), (1, 256), (256, 2999), (2999, 3000)):
        out = np.empty(b - a)
        CK.noise_sigma_kernel(float(counter0 + a * step), step, fs, period_s, jitter, -95.0, out, origin_s)
        parts.append(out)
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def ref_origin_tolerance_s(t0_s: float, fs_hz: float) -> float:
    """Two samples plus 1e-15 of the time (about seven float64 spacings at UNIX time)."""
    return 2.0 / fs_hz + 1e-15 * abs(t0_s)


def test_origin_tolerance_s_random_and_edges(rng):
    """The formula, bit for bit (the kernel is compiled without fastmath), at random times and
    rates, at 0, negative times, UNIX times and non-finite times. A pure function of two
    scalars: "chunked" has no meaning for it."""
    ts = np.concatenate([rng.uniform(-1e10, 1e10, 200), rng.uniform(0, 100, 50), [0.0, -0.0, 1.7e9, -1.7e9,
                                                                                  5e-324, 1e300]])
    for fs in (2e6, 1e5, 30.72e6, 1.0):
        for t0 in ts:
            assert KB.origin_tolerance_s(float(t0), fs) == ref_origin_tolerance_s(float(t0), fs)
    assert math.isnan(KB.origin_tolerance_s(math.nan, 2e6))
    assert KB.origin_tolerance_s(math.inf, 2e6) == math.inf == KB.origin_tolerance_s(-math.inf, 2e6)


def test_origin_tolerance_s_separates_continuation_from_gap(rng):
    """What it is for: a block that continues the samples so far (its start computed as
    ``t_first + counter / fs``, rounded) is within it, as is one a sample off; a gap of three
    samples is not near t = 0, and at UNIX time a gap of two samples plus ten float spacings is
    not (there the tolerance is two samples plus about seven spacings of 2.4e-7 s: 1.7 us, i.e.
    at 2 MS/s up to ~5 samples of gap read as a continuation)."""
    fs = 2e6
    for _ in range(200):
        t_first = float(rng.uniform(1.0e9, 2.0e9))
        counter = float(rng.integers(1, 2 ** 36))
        origin = t_first  # placed at the first block (counter 0)
        expected = origin + counter / fs
        t0 = t_first + counter / fs
        tol = KB.origin_tolerance_s(t0, fs)
        assert abs(t0 - expected) <= tol
        assert abs((t0 + 1.0 / fs) - expected) <= tol
        assert abs((t0 + 2.0 / fs + 10 * np.spacing(t0)) - expected) > tol
        spacings = (tol - 2.0 / fs) / np.spacing(t0)
        assert 4.0 <= spacings <= 9.0
    for t_first in rng.uniform(0.0, 100.0, 50):
        counter = float(rng.integers(1, 2 ** 26))
        t0 = t_first + counter / fs
        tol = KB.origin_tolerance_s(t0, fs)
        assert abs(t0 - (t_first + counter / fs)) <= tol and abs(t0 + 1.0 / fs - (t_first + counter / fs)) <= tol
        assert abs((t0 + 3.0 / fs) - (t_first + counter / fs)) > tol
