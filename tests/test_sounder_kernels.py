"""Every numba kernel of the sounder core against a plain numpy reference: random, edge, chunked."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sounder import InputError, SounderConfig, Transmitter
from sounder._kernels_aerpaw import costas_kernel, fll_rrc_decimate_kernel, roll_measure_kernel
from sounder.convert import fc32_to_sc16, sc16_to_fc32
from sounder.rrc import rrc_taps
from sounder.rx_aerpaw import AerpawReceiver, band_edge_prototype, loop_gains

__all__: list[str] = []

TWO_PI = np.float32(2 * math.pi)


# ---- numpy references ----------------------------------------------------------------------
def ref_sc16_to_fc32(iq):
    return ((iq[:, 0].astype(np.float64) + 1j * iq[:, 1]) / 32767).astype(np.complex64)


def ref_fc32_to_sc16(x):
    parts = np.stack([x.real, x.imag], axis=1).astype(np.float64) * 32767
    return np.clip(np.rint(parts), -32768, 32767).astype(np.int16)


def _loop_step(phase, freq, err, alpha, beta, fmax, fmin):
    freq = np.float32(freq + beta * err)
    phase = np.float32(phase + freq + alpha * err)
    while phase > TWO_PI:
        phase = np.float32(phase - TWO_PI)
    while phase < -TWO_PI:
        phase = np.float32(phase + TWO_PI)
    return phase, np.float32(min(max(freq, fmin), fmax))


def ref_fll_rrc_decimate(x, proto, rrc, alpha, beta, fmax, decim, errors=None):
    """GNU Radio's fll_band_edge_cc (both filters as written, |lower|^2 - |upper|^2, the NCO as
    ``exp(j*phase)`` of the float32 phase every sample), then the RRC and keep_one_in_n, one
    sample at a time with numpy dot products. Each sample's loop error is appended to *errors*."""
    nb, nr = proto.size, rrc.size
    hist = max(nb, nr) - 1
    w = np.zeros(hist + x.size, np.complex64)
    phase = freq = np.float32(0)
    out, count = [], 0
    for i in range(x.size):
        w[hist + i] = x[i] * np.complex64(np.exp(1j * np.float64(phase)))
        win = w[hist + i - nb + 1: hist + i + 1]
        upper = np.dot(proto, win)          # GNU Radio's d_filter_lower output ("out_upper")
        lower = np.dot(np.conj(proto), win)  # d_filter_upper output ("out_lower")
        err = np.float32(abs(lower) ** 2 - abs(upper) ** 2)
        if errors is not None:
            errors.append(err)
        phase, freq = _loop_step(phase, freq, err, alpha, beta, fmax, -fmax)
        count += 1
        if count == decim:
            count = 0
            out.append(np.dot(rrc, w[hist + i - nr + 1: hist + i + 1]))
    return np.array(out, np.complex64), phase, freq


def ref_costas(x, alpha, beta):
    phase = freq = np.float32(0)
    out = np.empty_like(x)
    for i in range(x.size):
        o = x[i] * np.complex64(np.exp(-1j * np.float64(phase)))
        out[i] = o
        err = np.float32(np.clip(o.real * o.imag, -1, 1))
        phase, freq = _loop_step(phase, freq, err, alpha, beta, 1.0, -1.0)
    return out, phase, freq


def ref_roll_measure(v):
    arg = int(np.argmax(np.abs(v)))
    c = np.roll(v, 2 - arg)
    return arg, abs(c[1] + c[2] + c[3]), abs(np.mean(c[2000:3000])), np.mean(np.abs(c[2000:3000]) ** 2)


# ---- sc16 <-> fc32 -------------------------------------------------------------------------
def test_sc16_to_fc32_random_edge_and_flat(rng):
    iq = rng.integers(-32768, 32768, size=(5000, 2)).astype(np.int16)
    iq[:4] = [[-32768, 32767], [0, 0], [32767, -32768], [1, -1]]
    got = sc16_to_fc32(iq)
    np.testing.assert_allclose(got, ref_sc16_to_fc32(iq), rtol=0, atol=2e-7)
    np.testing.assert_array_equal(sc16_to_fc32(iq.reshape(-1)), got)
    assert sc16_to_fc32(np.zeros((0, 2), np.int16)).size == 0


def test_fc32_to_sc16_random_saturation_and_roundtrip(rng):
    x = ((rng.standard_normal(5000) + 1j * rng.standard_normal(5000)) * 0.7).astype(np.complex64)
    x[:3] = [1.5 - 2j, -1.0 + 1.0j, 0.5 / 32767 + 0j]  # saturate both ways, a rounding tie
    np.testing.assert_array_equal(fc32_to_sc16(x), ref_fc32_to_sc16(x))
    small = (x / 4).astype(np.complex64)
    assert np.abs(sc16_to_fc32(fc32_to_sc16(small)) - small).max() <= np.sqrt(2) * 0.5 / 32767 + 1e-7


def test_conversion_chunked_equals_one_shot(rng):
    x = (rng.standard_normal(4097) * 0.3 + 0.1j).astype(np.complex64)
    parts = np.array_split(x, [1, 100, 2048])
    np.testing.assert_array_equal(np.concatenate([fc32_to_sc16(p) for p in parts]), fc32_to_sc16(x))


def test_conversion_errors():
    with pytest.raises(InputError, match="NaN"):
        fc32_to_sc16(np.array([1 + 1j, complex(np.nan, 0)], np.complex64))
    with pytest.raises(InputError, match="int16"):
        sc16_to_fc32(np.zeros((3, 2), np.float32))
    with pytest.raises(InputError, match="even"):
        sc16_to_fc32(np.zeros(3, np.int16))
    with pytest.raises(InputError, match="shape"):
        sc16_to_fc32(np.zeros((3, 3), np.int16))


# ---- FLL + RRC + decimation ---------------------------------------------------------------
def _front_args(config=SounderConfig(), bw=2 * math.pi / 16 / 100):
    proto = band_edge_prototype(config.sps, config.rolloff, 33)
    rrc = rrc_taps(1.0, config.sample_rate_hz, config.chip_rate_hz, config.rolloff, config.ntaps)
    rrc = rrc[::-1].astype(np.float32)
    a, b = loop_gains(bw)
    fmax = np.float32(2 * math.pi * 2 / config.sps)
    return proto, rrc, np.float32(a), np.float32(b), fmax


def _run_front_kernel(x, proto, rrc, a, b, fmax, decim, chunks):
    hist = max(rrc.size - 1, proto.size + 1)
    tail = np.zeros(hist, np.float32), np.zeros(hist, np.float32)
    loop = np.array([0, 0, a, b, fmax, -fmax, 1, 0], np.float32)
    count, outs = 0, []
    for part in np.array_split(x, chunks) if isinstance(chunks, list) else [x]:
        part = np.ascontiguousarray(part)
        wr = np.empty(hist + part.size, np.float32)
        wi = np.empty(hist + part.size, np.float32)
        wr[:hist], wi[:hist] = tail
        out = np.empty(part.size // decim + 1, np.complex64)
        freq = np.empty(out.size, np.float32)
        n, count = fll_rrc_decimate_kernel(part, wr, wi, hist, proto.real.astype(np.float32).copy(),
                                           proto.imag.astype(np.float32).copy(), rrc, loop, count, decim, out, freq)
        if n:
            assert freq[n - 1] == loop[1] or count != 0  # the last kept sample's frequency
        tail = wr[:hist].copy(), wi[:hist].copy()
        outs.append(out[:n])
    return np.concatenate(outs), loop


def _test_signal(rng, n, cfo_hz=1500.0, snr_amp=0.05):
    x = Transmitter().generate(n) * np.exp(2j * np.pi * cfo_hz * np.arange(n) / 2e6)
    x = x + snr_amp * (rng.standard_normal(n) + 1j * rng.standard_normal(n))
    return x.astype(np.complex64)


def test_fll_rrc_decimate_matches_reference(rng):
    x = _test_signal(rng, 3000)
    proto, rrc, a, b, fmax = _front_args()
    # a large loop bandwidth, so the loop really moves within 3000 samples
    a, b = (np.float32(v) for v in loop_gains(0.05))
    got, loop = _run_front_kernel(x, proto, rrc, a, b, fmax, 16, None)
    ref, phase, freq = ref_fll_rrc_decimate(x, proto, rrc, a, b, fmax, 16)
    assert got.size == ref.size == 3000 // 16
    assert np.abs(got - ref).max() <= 2e-3 * np.abs(ref).max()
    assert loop[1] == pytest.approx(freq, rel=1e-2, abs=1e-5)
    assert abs(loop[1]) > 1e-4  # the loop did move


def test_fll_nco_phasor_follows_the_phase(rng):
    # The kernel carries exp(j*phase) as a phasor rebuilt each sample from sincos(phase + freq)
    # and a series in (alpha+beta)*error; it must stay on exp(j*phase) with no drift, and the
    # output must stay on GNU Radio's (sincos every sample) over many loop time constants.
    x = _test_signal(rng, 40000, cfo_hz=-3000.0, snr_amp=0.05)
    proto, rrc, a, b, fmax = _front_args()
    a, b = (np.float32(v) for v in loop_gains(0.02))
    loops = []
    for chunks in (None, [7, 1000, 20000]):
        got, loop = _run_front_kernel(x, proto, rrc, a, b, fmax, 16, chunks)
        assert abs(complex(loop[6], loop[7]) - np.exp(1j * np.float64(loop[0]))) < 2e-6
        loops.append(loop)
    np.testing.assert_array_equal(loops[0], loops[1])
    ref, phase, freq = ref_fll_rrc_decimate(x, proto, rrc, a, b, fmax, 16)
    assert np.abs(got - ref).max() <= 2e-3 * np.abs(ref).max()  # measured 1.3e-5 (float32 rounding)
    assert loops[0][1] == pytest.approx(freq, rel=1e-3)
    assert loops[0][1] == pytest.approx(2 * np.pi * 3000 / 2e6, rel=0.05)  # derotates the -3 kHz offset


def test_fll_nco_large_steps_fall_back_to_sincos(rng):
    # A strong input makes (alpha+beta)*error exceed the series' range (0.1 rad), so the kernel
    # takes the sincos(phase) path on those samples; it must agree with the reference there too.
    # (at amplitude 3 the loop still converges; much stronger inputs make it chaotic, and then
    # any float32 rounding difference, GNU Radio's own included, changes the trajectory)
    x = _test_signal(rng, 3000, cfo_hz=20000.0, snr_amp=0.05) * np.complex64(3.0)
    proto, rrc, a, b, fmax = _front_args()
    a, b = (np.float32(v) for v in loop_gains(0.05))
    errors: list = []
    ref, phase, freq = ref_fll_rrc_decimate(x, proto, rrc, a, b, fmax, 16, errors)
    steps = (a + b) * np.abs(np.array(errors))
    assert 0.01 < np.mean(steps > 0.1) < 0.5  # both NCO paths are exercised (measured 6.5%)
    got, loop = _run_front_kernel(x, proto, rrc, a, b, fmax, 16, None)
    assert np.abs(got - ref).max() <= 2e-3 * np.abs(ref).max()  # measured 3e-5
    assert loop[1] == pytest.approx(freq, rel=1e-2, abs=1e-5)
    assert abs(complex(loop[6], loop[7]) - np.exp(1j * np.float64(loop[0]))) < 2e-6


def test_fll_rrc_decimate_edge_inputs():
    proto, rrc, a, b, fmax = _front_args()
    zeros = np.zeros(100, np.complex64)
    got, loop = _run_front_kernel(zeros, proto, rrc, a, b, fmax, 16, None)
    assert got.size == 6 and np.all(got == 0) and loop[0] == 0 and loop[1] == 0
    empty, _ = _run_front_kernel(np.zeros(0, np.complex64), proto, rrc, a, b, fmax, 16, None)
    assert empty.size == 0
    # a strong band-edge tone drives the loop into GNU Radio's frequency_limit()
    tone = (10.0 * np.exp(2j * np.pi * 0.06 * np.arange(2000))).astype(np.complex64)
    limit = np.float32(0.01)
    fast_a, fast_b = (np.float32(v) for v in loop_gains(0.05))
    _, loop = _run_front_kernel(tone, proto, rrc, fast_a, fast_b, limit, 16, None)
    assert abs(loop[1]) == pytest.approx(limit)
    assert abs(loop[0]) <= 2 * math.pi


def test_fll_rrc_decimate_chunked_equals_one_shot(rng):
    x = _test_signal(rng, 20000)
    proto, rrc, a, b, fmax = _front_args()
    once, loop1 = _run_front_kernel(x, proto, rrc, a, b, fmax, 16, None)
    parts, loop2 = _run_front_kernel(x, proto, rrc, a, b, fmax, 16, [1, 17, 160, 161, 5000, 5001, 19999])
    np.testing.assert_array_equal(parts, once)
    np.testing.assert_array_equal(loop1, loop2)


# ---- Costas ---------------------------------------------------------------------------------
def test_costas_matches_reference_and_chunks(rng):
    bits = rng.integers(0, 2, 4000) * 2 - 1
    x = (bits * np.exp(1j * (0.7 + 0.01 * np.arange(4000))) + 0.1 * rng.standard_normal(4000)).astype(np.complex64)
    a, b = loop_gains(0.5)
    ref, phase, freq = ref_costas(x, np.float32(a), np.float32(b))
    loop = np.array([0, 0, a, b, 1, -1], np.float32)
    got = np.empty_like(x)
    freqs = np.empty(x.size, np.float32)
    costas_kernel(x, loop, got, freqs)
    assert freqs[-1] == loop[1]
    np.testing.assert_allclose(got, ref, atol=1e-4)
    assert loop[1] == pytest.approx(0.01, abs=5e-3)  # it tracked the 0.01 rad/sample offset
    loop2 = np.array([0, 0, a, b, 1, -1], np.float32)
    pieces = []
    for part in np.array_split(x, [1, 2, 999, 3000]):
        out = np.empty_like(part)
        costas_kernel(np.ascontiguousarray(part), loop2, out, np.empty(part.size, np.float32))
        pieces.append(out)
    np.testing.assert_array_equal(np.concatenate(pieces), got)
    np.testing.assert_array_equal(loop, loop2)
    # in-place operation (as the receiver uses it) gives the same result
    loop3 = np.array([0, 0, a, b, 1, -1], np.float32)
    y = x.copy()
    costas_kernel(y, loop3, y, np.empty(y.size, np.float32))
    np.testing.assert_array_equal(y, got)


# ---- roll and formulas ---------------------------------------------------------------------
@pytest.mark.parametrize("peak_at", [0, 1, 2, 3, 2500, 4093, 4094])
def test_roll_measure_matches_numpy(rng, peak_at):
    v = (rng.standard_normal(4095) + 1j * rng.standard_normal(4095)).astype(np.complex64)
    v[peak_at] = 500 + 200j  # peaks at the edges exercise the circular roll
    got = roll_measure_kernel(v.astype(np.complex128), 2000, 3000)
    ref = ref_roll_measure(v.astype(np.complex128))
    assert got[0] == ref[0] == peak_at
    np.testing.assert_allclose(got[1:], ref[1:], rtol=1e-9)


def test_roll_measure_ties_pick_first_like_argmax():
    v = np.zeros(4095, np.complex128)
    v[[10, 20]] = 3.0
    assert roll_measure_kernel(v, 2000, 3000)[0] == 10


# ---- the whole receiver ---------------------------------------------------------------------
def test_aerpaw_receiver_chunked_equals_one_shot(rng):
    config = SounderConfig()
    x = _test_signal(rng, 4 * config.period_samples + 123, cfo_hz=-800.0)
    once = AerpawReceiver(config).process(x)
    rx = AerpawReceiver(config)
    got = []
    for part in np.array_split(x, [1, 15, 16, 4095, 65519, 65520, 200000]):
        got += rx.process(part)
    assert len(got) == len(once) == 4
    for a, b in zip(got, once):
        assert a.to_dict() == b.to_dict()
