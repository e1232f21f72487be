"""``sounder._kernels_fast.track_periods`` (the fast receiver's tracking loops) and its inlined
helpers against a plain-Python/numpy reference: random, edge and chunked inputs.

The reference (``ref_track_periods``) is written from the kernel's documented behaviour (the
module docstrings of ``_kernels_fast`` and ``rx_fast``): per period, the matched filter at the
code start the loops predict (CIC then the chip-rate FIR, both as numpy correlations), the
derotation by the carrier estimate, the despread sums, the validity check, the code-phase
discriminator, the re-timing of a fresh or clearly displaced period, the second-order DLL, the
FLL from the phase advance of the peak, the lock decision and the SNR. It is one ordinary Python
loop in float64 and calls no numba function.

Tolerances. The kernel filters and despreads in float32 (sums of ~4000 float32 products, with
reassociation allowed) and runs the loops in float64; the reference runs everything in float64.
Measured on these inputs: the despread sums agree to 3e-7 relative, each despread sample to 9e-7
of the rms sample. The tolerances allow ~10x that (``REL_SUM = 2e-6``, ``REL_D = 1e-5``) and
propagate it through the loops:

* dB values: an amplitude error of ``REL_SUM`` is 1.7e-5 dB; allowed 5e-5 dB (power). The
  quality's off-peak window sum partly cancels (weights up to ~40 on terms of both signs), so
  its relative error is larger (measured 4x the power's, 1.7e-5 dB): 5e-4 dB. The SNR is a difference of nearly equal powers: an error
  ``2*REL_SUM`` in the sums is ``4.34 * 2*REL_SUM * (1 + S/N)`` dB (0.05 dB at the clean
  waveform's 34 dB, 3.5e-5 dB at 0 dB), plus 1e-5 dB.
* carrier: the FLL's measured phase advance is off by ~``REL_SUM`` rad over one period
  (32.76 ms): 1e-5 Hz; allowed 5e-5 Hz; the carrier phase (its integral): 2e-5 rad.
* code phase: the discriminator's value is off by ~``REL_SUM``, its slope ~1 per chip: 2e-6
  chips = 3e-5 samples; allowed 5e-5 samples (predicted start, rate) and 5e-6 chips (delay).
* every discrete decision (start sample, valid, detected, locked, misses, fresh, slot, the
  number of periods) must be equal: the inputs keep the quantities behind them many orders of
  magnitude further than 1e-5 from their thresholds.

Chunked: the kernel keeps no state outside ``st`` (scratch is overwritten per period), so one
call per period, or calls that stop because the data run out and resume with more data at
another ``base``, must equal one call over everything bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sounder import SounderConfig
from sounder import _kernels_fast as K
from sounder.rx_fast import LEAD, FastReceiver, matched_filter_design
from sounder.tx import waveform_period

CFG = SounderConfig()
P = CFG.period_samples
FS = CFG.sample_rate_hz
SPS = CFG.sps
N = CFG.n_chips
DESIGN = matched_filter_design(CFG)
_RX = FastReceiver(CFG)
PR = _RX._params.copy()
CHIPS = _RX._engine.chips
WEIGHTS = _RX._engine.weights
N_ROWS = _RX._engine.n_rows
N_Y = N + 2 * LEAD
PRE = int(PR[K.PR_PRE])
POST = int(PR[K.PR_POST])
WAVE = waveform_period(CFG).astype(np.complex128)
P_TX = float(np.mean(np.abs(WAVE) ** 2))

# tolerances (see the module docstring)
REL_SUM = 2e-6     # despread sums (c0 ...), relative
REL_D = 1e-5       # despread samples, of the rms sample
DB_TOL = 5e-5      # power_db
QUALITY_DB_TOL = 5e-4
HZ_TOL = 5e-5
PHASE_TOL = 2e-5
SAMPLES_TOL = 5e-5
CHIPS_TOL = 5e-6


def snr_tol_db(snr_db: np.ndarray) -> np.ndarray:
    """An error 2*REL_SUM in the sums moves the SNR by 4.34 * 2*REL_SUM * (1 + S/N) dB."""
    lin = 10.0 ** (np.where(np.isfinite(snr_db), snr_db, 0.0) / 10.0)
    return 1e-5 + 10 / math.log(10) * 2 * REL_SUM * (1.0 + lin)


# ---- the reference -------------------------------------------------------------------------------
def ref_wrap(phase: float) -> float:
    """A phase in [-pi, pi)."""
    return (phase + math.pi) % (2.0 * math.pi) - math.pi


def ref_db20(v: float) -> float:
    return 20.0 * math.log10(v) if v > 0 else -math.inf


def ref_snr_db(c0_abs2: float, power_sum: float, n: int) -> float:
    """Es/N0 from one period: ``|c0|^2 = n^2 S + n N`` and ``sum|y|^2 = n (S + N)``."""
    p_y = power_sum / n
    signal = (c0_abs2 / n ** 2 - p_y / n) / (1.0 - 1.0 / n)
    noise = p_y - signal
    if not noise > 0:
        return math.inf if signal > 0 else math.nan
    if not signal > 0:
        return -math.inf
    return 10.0 * math.log10(signal / noise)


def ref_matched_filter(x: np.ndarray, first: int, design=DESIGN, n_rows: int = N_ROWS, n_y: int = N_Y):
    """Chip-rate outputs on time (``y``) and half a chip late (``h``) of the two-stage filter for
    the window starting at ``x[first]``: ``z[m] = sum_k cic[k] x[first + d1 m + k]``, then
    ``y[j] = sum_i g[i] z[4 j + i]`` and ``h[j] = sum_i g[i] z[4 j + 2 + i]``.

    Zero taps are left out of the FIR (the kernel skips them, so a NaN sample they alone would
    meet never reaches the output; with exact arithmetic the terms are zero anyway)."""
    with np.errstate(invalid="ignore", over="ignore"):  # a non-finite sample spreads, as it should
        return _ref_matched_filter(x, first, design, n_rows, n_y)


def _ref_matched_filter(x, first, design, n_rows, n_y):
    n_z = 4 * n_rows
    cic = design.cic.astype(np.float64)
    w = x[first: first + design.d1 * (n_z - 1) + cic.size].astype(np.complex128)
    z = np.correlate(w, cic, "valid")[:: design.d1][:n_z]  # correlate: no flip of the taps
    assert z.size == n_z
    g = design.g.astype(np.float64)
    taps = np.flatnonzero(g)
    y = np.zeros(n_y, complex)
    h = np.zeros(n_y, complex)
    j = np.arange(n_y)
    for i in taps:
        y += g[i] * z[4 * j + i]
        h += g[i] * z[4 * j + 2 + i]
    return y, h


def ref_measure(y: np.ndarray, h: np.ndarray, cfo: float, phase: float, need_el: bool, lead: int = LEAD,
                chips=CHIPS, weights=WEIGHTS):
    """Derotate (chip ``i`` by ``exp(-j (phase + 2 pi cfo i sps / fs))``) and despread one period."""
    with np.errstate(invalid="ignore", over="ignore"):
        return _ref_measure(y, h, cfo, phase, need_el, lead, chips, weights)


def _ref_measure(y, h, cfo, phase, need_el, lead, chips, weights):
    n = chips.size
    i = np.arange(-lead, n + lead)
    rot = np.exp(-1j * (phase + 2.0 * np.pi * cfo * i * SPS / FS))
    d = y * rot
    s = chips.astype(np.float64)
    a = d[lead: lead + n]
    m = {"c_m1": np.dot(s, d[lead - 1: lead - 1 + n]), "c0": np.dot(s, a),
         "c_p1": np.dot(s, d[lead + 1: lead + 1 + n]), "off": np.dot(weights.astype(np.float64), a),
         "pw": float(np.sum(np.abs(a) ** 2)), "d": d, "late": complex(np.nan, np.nan), "early": complex(np.nan, np.nan)}
    if need_el:
        # h[k] lies half a chip after chip k: its own carrier phase is half a chip further on
        half = np.exp(-1j * np.pi * cfo * SPS / FS)
        hd = h * rot * half
        m["late"] = np.dot(s, hd[lead: lead + n])
        m["early"] = np.dot(s, hd[lead - 1: lead - 1 + n])
    m["valid"] = bool(np.isfinite([m["c_m1"], m["c0"], m["c_p1"], m["off"], m["pw"]]).all()
                      and (not need_el or np.isfinite([m["late"], m["early"]]).all()))
    return m


def ref_code_error(m, need_el: bool, design=DESIGN) -> float:
    """Chips, late positive: ``Re((c(+1/2) - c(-1/2)) c0*) / |c0|^2`` through the early/late table,
    or ``Re((c(+1) - c(-1)) c0*) / |c0|^2`` through the chip-spaced one."""
    den = abs(m["c0"]) ** 2
    if not den > 0:
        return 0.0
    if need_el:
        v = ((m["late"] - m["early"]) * np.conj(m["c0"])).real / den
        return float(np.interp(v, design.disc_value, design.disc_eps))
    v = ((m["c_p1"] - m["c_m1"]) * np.conj(m["c0"])).real / den
    return float(np.interp(v, design.disc1_value, design.disc1_eps))


def ref_track_periods(x: np.ndarray, base: int, end: int, st: np.ndarray, pr: np.ndarray, slots: int,
                      design=DESIGN):
    """The tracking loops, one period per iteration. Returns ``(count, res, d, st)``; ``st`` is a
    new array (the input is not changed); row ``k`` of ``d`` holds period ``k``'s despread samples."""
    st = st.astype(np.float64).copy()
    res = np.full((slots, K.RES_SIZE), np.nan)
    d_rows = np.full((slots, N_Y), np.nan + 0j)
    sps, fs = pr[K.PR_SPS], pr[K.PR_FS]
    pre, post, margin = int(pr[K.PR_PRE]), int(pr[K.PR_POST]), int(sps)
    lost_after = pr[K.PR_LOST_AFTER]

    def fits(s: int) -> bool:
        return s - pre - margin >= base and s + post + margin <= end

    def measure(s: int, need_el: bool):
        y, h = ref_matched_filter(x, s - pre - base, design)
        return ref_measure(y, h, st[K.ST_CFO], st[K.ST_PHASE], need_el)

    count = 0
    for k in range(slots):
        start = math.floor(st[K.ST_T_PRED] + 0.5)
        if not fits(start):
            break
        if not math.isnan(st[K.ST_LAST_START]):  # the carrier phase continues from the last code start
            st[K.ST_PHASE] = ref_wrap(st[K.ST_PHASE] + 2 * math.pi * st[K.ST_CFO] * (start - st[K.ST_LAST_START]) / fs)
        need_el = not st[K.ST_LAST_RHO] >= pr[K.PR_CHIP_DISC_SNR]  # else the chip-spaced pair is as good
        m = measure(start, need_el)
        rho, eps, detected = 0.0, 0.0, False
        if m["valid"]:
            rho = abs(m["c0"]) ** 2 / m["pw"] if m["pw"] > 0 else 0.0
            detected = rho >= pr[K.PR_TRACK_THR]
            if detected:
                eps = ref_code_error(m, need_el, design)
                retime = abs(eps) * sps > 2.0 and (st[K.ST_FRESH] > 0 or rho >= pr[K.PR_RETIME_SNR])
                new_start = math.floor(start + eps * sps + 0.5)
                if retime and fits(new_start):
                    # redo the period on time: code loop restarted there, phase carried over
                    st[K.ST_PHASE] = ref_wrap(st[K.ST_PHASE] + 2 * math.pi * st[K.ST_CFO] * (new_start - start) / fs)
                    start = new_start
                    st[K.ST_T_PRED] = float(start)
                    m = measure(start, need_el)
                    rho = abs(m["c0"]) ** 2 / m["pw"] if m["pw"] > 0 else 0.0
                    detected = m["valid"] and rho >= pr[K.PR_TRACK_THR]
                    eps = ref_code_error(m, need_el, design) if detected else 0.0
        row = res[k]
        row[K.RES_SLOT] = k
        d_rows[k] = m["d"]
        row[K.RES_START] = start
        count += 1
        if not m["valid"]:  # NaN period: reported, not locked, the loops coast
            st[K.ST_INVALID] += 1
            st[K.ST_MISSES] += 1
            st[K.ST_LAST_C0_RE] = math.nan
            st[K.ST_LAST_RHO] = 0.0
            st[K.ST_LAST_START] = start
            st[K.ST_T_PRED] += st[K.ST_RATE]
            row[K.RES_LOCKED] = 0.0
            row[K.RES_VALID] = 0.0
            if st[K.ST_MISSES] >= lost_after:
                break
            continue
        c0 = complex(m["c0"])
        cfo_used = st[K.ST_CFO]
        st[K.ST_FRESH] = 0.0
        snr_db = ref_snr_db(abs(c0) ** 2, m["pw"], N)
        st[K.ST_LAST_RHO] = N * 10 ** (snr_db / 10) if math.isfinite(snr_db) else (math.inf if snr_db > 0 else 0.0)
        if detected:
            st[K.ST_MISSES] = 0.0
            weight = rho / (rho + pr[K.PR_LOOP_SNR_REF])
            err = start + eps * sps - st[K.ST_T_PRED]
            st[K.ST_T_PRED] += pr[K.PR_DLL] * weight * err
            st[K.ST_RATE] += pr[K.PR_DLL_RATE] * weight * err
            if not math.isnan(st[K.ST_LAST_C0_RE]) and not math.isnan(st[K.ST_LAST_START]):
                dt = (start - st[K.ST_LAST_START]) / fs
                advance = np.angle(c0 * complex(st[K.ST_LAST_C0_RE], -st[K.ST_LAST_C0_IM]))
                f_hat = 0.5 * (st[K.ST_LAST_CFO] + cfo_used) + advance / (2 * math.pi * dt)
                st[K.ST_CFO] = cfo_used + pr[K.PR_FLL] * weight * (f_hat - cfo_used)
            st[K.ST_LAST_C0_RE], st[K.ST_LAST_C0_IM] = c0.real, c0.imag
        else:
            st[K.ST_MISSES] += 1
            st[K.ST_LAST_C0_RE] = math.nan
        st[K.ST_LAST_CFO] = cfo_used
        st[K.ST_LAST_START] = start
        locked = st[K.ST_MISSES] < lost_after
        kappa = pr[K.PR_KAPPA] / float(np.interp(cfo_used, design.cfo_grid_hz, design.cfo_gain))
        peak = abs(m["c_m1"] + m["c0"] + m["c_p1"]) * kappa
        mean = abs(m["off"]) * kappa / pr[K.PR_MEAN_LEN]
        row[K.RES_POWER_DB] = ref_db20(peak) - pr[K.PR_GAIN_RX_DB]
        row[K.RES_QUALITY_DB] = ref_db20(peak) - ref_db20(mean)
        row[K.RES_SNR_DB] = snr_db
        row[K.RES_CFO_HZ] = cfo_used
        row[K.RES_DELAY_CHIPS] = ((start + eps * sps) / sps) % N
        row[K.RES_LOCKED] = float(locked)
        row[K.RES_VALID] = 1.0
        st[K.ST_T_PRED] += st[K.ST_RATE]
        if not locked:
            break
    return count, res[:count], d_rows[:count], st


# ---- running the kernel ----------------------------------------------------------------------------
class Scratch:
    """The kernel's scratch buffers (as ``FastReceiver`` sizes them), filled with NaN so that a row
    the kernel should write but does not shows."""

    def __init__(self, slots: int) -> None:
        self.zf = np.full(2 * 4 * N_ROWS, np.nan, np.float32)
        self.planes = np.full((2, 4, N_ROWS), np.nan, np.float32)
        self.y_re, self.y_im, self.h_re, self.h_im, self.rot_re, self.rot_im = (
            np.full(N_Y, np.nan, np.float32) for _ in range(6))
        self.d_re = np.full((slots, N_Y), np.nan, np.float32)
        self.d_im = np.full((slots, N_Y), np.nan, np.float32)
        self.res = np.full((slots, K.RES_SIZE), np.nan)


def run_track(x64: np.ndarray, base: int, end: int, st: np.ndarray, slots: int, pr=PR, design=DESIGN):
    """One call of the kernel on complex64 samples ``x64`` (``x64[0]`` is stream index *base*).
    ``st`` is updated in place; returns ``(count, res, d)`` (copies of the written rows)."""
    s = Scratch(slots)
    fast = design.d1 == 4 and np.array_equal(design.cic, [1, 2, 3, 4, 3, 2, 1])
    count = K.track_periods(
        x64.view(np.float32), base, end, st, pr, fast, design.d1, design.cic, design.g4, LEAD, N, CHIPS, WEIGHTS,
        design.cfo_grid_hz, design.cfo_gain, design.disc_value, design.disc_eps, design.disc1_value,
        design.disc1_eps, s.zf, s.planes, s.y_re, s.y_im, s.h_re, s.h_im, s.rot_re, s.rot_im, s.d_re, s.d_im, s.res)
    d = s.d_re.astype(np.complex128)
    d.imag = s.d_im  # not re + 1j*im: 1j*inf is a NaN with a warning
    d = d[:count]
    return count, s.res[:count].copy(), d


def fresh_state(code_start: float, cfo_hz: float, rate: float = float(P)) -> np.ndarray:
    """The state right after an acquisition (as ``FastReceiver._reset_track`` sets it)."""
    st = np.zeros(K.ST_SIZE)
    st[K.ST_T_PRED] = code_start
    st[K.ST_RATE] = rate
    st[K.ST_CFO] = st[K.ST_LAST_CFO] = cfo_hz
    st[K.ST_LAST_START] = st[K.ST_LAST_C0_RE] = st[K.ST_LAST_C0_IM] = np.nan
    st[K.ST_FRESH] = 1.0
    return st


def signal(rng, n_periods: int, delay: float, cfo_hz: float, esn0_db: float, amp: float = 1.0) -> np.ndarray:
    """The periodic waveform delayed by *delay* samples (band-limited), at *cfo_hz*, in AWGN at
    Es/N0 *esn0_db* (``inf``: clean); complex64 (the kernel's input type)."""
    x = np.tile(WAVE, n_periods)
    f = np.fft.fftfreq(x.size)
    x = np.fft.ifft(np.fft.fft(x) * np.exp(-2j * np.pi * f * delay))
    x = amp * x * np.exp(1j * (2 * np.pi * cfo_hz * np.arange(x.size) / FS + 0.4))
    if np.isfinite(esn0_db):
        sigma2 = amp ** 2 * P_TX * SPS / 10 ** (esn0_db / 10)
        x = x + np.sqrt(sigma2 / 2) * (rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size))
    return x.astype(np.complex64)


def assert_close(got, want, tol, what: str) -> None:
    """Equal non-finite values (NaN, +-inf) where the reference has them, else within *tol*
    (a scalar or one per element)."""
    got, want = np.asarray(got, float), np.asarray(want, float)
    finite = np.isfinite(want)
    np.testing.assert_array_equal(got[~finite], want[~finite], err_msg=what)
    err = np.abs(got[finite] - want[finite])
    bound = np.broadcast_to(tol, want.shape)[finite]
    assert np.all(err <= bound), f"{what}: error {err.max():.3g} (allowed {bound[np.argmax(err - bound)]:.3g})"


def assert_rows_match(res, want, d, want_d):
    """Kernel rows against reference rows (tolerances: module docstring)."""
    assert res.shape == want.shape
    for col in (K.RES_START, K.RES_LOCKED, K.RES_VALID, K.RES_SLOT):
        np.testing.assert_array_equal(res[:, col], want[:, col], err_msg=f"column {col}")
    for col, tol in ((K.RES_POWER_DB, DB_TOL), (K.RES_QUALITY_DB, QUALITY_DB_TOL),
                     (K.RES_SNR_DB, snr_tol_db(want[:, K.RES_SNR_DB])), (K.RES_CFO_HZ, HZ_TOL),
                     (K.RES_DELAY_CHIPS, CHIPS_TOL)):
        assert_close(res[:, col], want[:, col], tol, f"column {col}")
    for k in range(res.shape[0]):
        if want[k, K.RES_VALID]:
            scale = float(np.sqrt(np.mean(np.abs(want_d[k]) ** 2)))
            assert np.abs(d[k] - want_d[k]).max() <= REL_D * scale, k
        else:
            assert not np.isfinite(d[k]).all()


def assert_state_match(st, want):
    for i in (K.ST_LAST_START, K.ST_MISSES, K.ST_FRESH, K.ST_INVALID):
        np.testing.assert_array_equal(st[i], want[i], err_msg=f"state {i}")
    np.testing.assert_allclose(st[[K.ST_T_PRED, K.ST_RATE]], want[[K.ST_T_PRED, K.ST_RATE]], rtol=0,
                               atol=SAMPLES_TOL)
    np.testing.assert_allclose(st[[K.ST_CFO, K.ST_LAST_CFO]], want[[K.ST_CFO, K.ST_LAST_CFO]], rtol=0, atol=HZ_TOL)
    assert abs(ref_wrap(st[K.ST_PHASE] - want[K.ST_PHASE])) < PHASE_TOL
    c0, c0_want = complex(st[K.ST_LAST_C0_RE], st[K.ST_LAST_C0_IM]), complex(want[K.ST_LAST_C0_RE],
                                                                              want[K.ST_LAST_C0_IM])
    if math.isnan(want[K.ST_LAST_C0_RE]):
        assert math.isnan(st[K.ST_LAST_C0_RE])
    else:
        assert abs(c0 - c0_want) <= REL_SUM * abs(c0_want)
    # last_rho = n * 10^(snr/10): the SNR's tolerance in dB as a relative one
    rho_tol = float(snr_tol_db(np.array([10 * math.log10(max(want[K.ST_LAST_RHO], 1e-300) / N)]))[0])
    np.testing.assert_allclose(st[K.ST_LAST_RHO], want[K.ST_LAST_RHO], rtol=rho_tol * math.log(10) / 10)


def check_against_reference(x, base, st0, slots, pr=PR):
    """Kernel and reference from the same state; returns the kernel's ``(count, res, st)``."""
    st = st0.copy()
    count, res, d = run_track(x, base, base + x.size, st, slots, pr)
    want_count, want, want_d, want_st = ref_track_periods(x, base, base + x.size, st0, pr, slots)
    assert count == want_count
    assert_rows_match(res, want, d, want_d)
    assert_state_match(st, want_st)
    return count, res, st


# ---- the helpers, one by one -----------------------------------------------------------------------
def test_interp1_matches_numpy_interp(rng):
    """``_interp1`` is ``numpy.interp`` for one value: random points, the nodes themselves, and
    both ends (clamped); the discriminator and carrier-gain tables of the design."""
    for xp, fp in ((DESIGN.disc_value, DESIGN.disc_eps), (DESIGN.disc1_value, DESIGN.disc1_eps),
                   (DESIGN.cfo_grid_hz, DESIGN.cfo_gain), (np.array([0.0, 1.0]), np.array([3.0, -1.0])),
                   (np.array([2.0]), np.array([5.0]))):
        lo, hi = xp[0], xp[-1]
        width = max(hi - lo, 1.0)
        xs = np.concatenate([rng.uniform(lo - 0.2 * width, hi + 0.2 * width, 300), xp, [lo, hi, -1e300, 1e300]])
        got = np.array([K._interp1(float(v), xp, fp) for v in xs])
        np.testing.assert_allclose(got, np.interp(xs, xp, fp), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("phase", [0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 1e-300, 2 * math.pi - 1e-12,
                                   7.5, -7.5, 1e4, -1e4, 123456.789])
def test_wrap_matches_reference(rng, phase):
    got = K._wrap(phase)
    assert -math.pi <= got < math.pi + 1e-12
    assert abs(ref_wrap(got - phase)) < 1e-10 * max(1.0, abs(phase))  # the same angle
    assert abs(got - ref_wrap(phase)) < 1e-10 * max(1.0, abs(phase)) or abs(abs(got) - math.pi) < 1e-9
    many = rng.uniform(-50.0, 50.0, 200)
    np.testing.assert_allclose([K._wrap(float(v)) for v in many], [ref_wrap(float(v)) for v in many], atol=1e-12)


def test_db20_matches_reference(rng):
    for v in np.concatenate([rng.uniform(1e-30, 1e6, 50), [1.0, 1e-300, 5e-324, 1e300]]):
        assert K._db20(float(v)) == pytest.approx(ref_db20(float(v)), rel=1e-14, abs=1e-12)
    for v in (0.0, -0.0, -1.0, -math.inf, math.nan):  # no positive amplitude: -inf
        assert K._db20(v) == -math.inf == ref_db20(v)
    assert K._db20(math.inf) == math.inf


def test_snr_db_matches_reference(rng):
    """Random peaks and powers, and the edges: no noise (+inf), no signal (-inf), neither (NaN),
    a peak below the noise floor."""
    n = N
    for _ in range(200):
        pw = float(rng.uniform(1.0, 1e4))
        c0_abs2 = float(pw * rng.uniform(0.5, 2 * n))
        assert K._snr_db(c0_abs2, pw, n) == pytest.approx(ref_snr_db(c0_abs2, pw, n), abs=1e-9)
    pw = 100.0
    clean = pw * n  # |c0|^2 = n * sum|y|^2: all the power is signal
    for c0_abs2, p, want in ((clean, pw, math.inf), (0.0, 0.0, math.nan), (pw, pw, -math.inf),
                             (0.5 * pw, pw, -math.inf), (2 * clean, pw, math.inf)):
        got, ref = K._snr_db(c0_abs2, p, n), ref_snr_db(c0_abs2, p, n)
        np.testing.assert_equal([got, ref], [want, want])


def test_finite_out_and_code_error(rng):
    """``_finite_out`` looks at the five sums and, when the early/late pair is on, at that pair;
    ``_code_error`` is the discriminator through the design's tables (both pairs), 0 at c0 = 0."""
    for _ in range(100):
        out = rng.standard_normal(13).astype(np.float32)
        out_el = rng.standard_normal(4).astype(np.float32)
        out[2:4] *= 30  # a peak well above the side lags
        m = {"c_m1": complex(out[0], out[1]), "c0": complex(out[2], out[3]), "c_p1": complex(out[4], out[5])}
        for el in (True, False):
            m["late"], m["early"] = complex(out_el[0], out_el[1]), complex(out_el[2], out_el[3])
            assert K._code_error(out, out_el, el, DESIGN.disc_value, DESIGN.disc_eps, DESIGN.disc1_value,
                                 DESIGN.disc1_eps) == pytest.approx(ref_code_error(m, el), abs=1e-6)
    out = np.ones(13, np.float32)
    out_el = np.ones(4, np.float32)
    assert K._finite_out(out, out_el, True)
    for i in range(13):
        bad = out.copy()
        bad[i] = np.nan if i % 2 else np.inf
        assert K._finite_out(bad, out_el, True) is (i >= 9)  # only c(-1), c0, c(+1), off, power count
    for i in range(4):
        bad = out_el.copy()
        bad[i] = np.nan
        assert not K._finite_out(out, bad, True) and K._finite_out(out, bad, False)
    out[2:4] = 0.0
    assert K._code_error(out, out_el, True, DESIGN.disc_value, DESIGN.disc_eps, DESIGN.disc1_value,
                         DESIGN.disc1_eps) == 0.0


@pytest.mark.parametrize("fast", [True, False])
def test_mf_into_and_measure_slot_match_reference(rng, fast):
    """One period through ``_mf_into`` (both stage-1 paths) and ``_measure_slot`` (with and without
    the early/late pair) against the numpy filter and despreader."""
    x = signal(rng, 2, 3.3, 700.0, 5.0)
    first = 100
    s = Scratch(3)
    K._mf_into(x.view(np.float32), first, fast, DESIGN.d1, DESIGN.cic, DESIGN.g4, N_Y, s.zf, s.planes, s.y_re,
               s.y_im)
    y, h = ref_matched_filter(x, first)
    scale = float(np.sqrt(np.mean(np.abs(y) ** 2)))
    assert np.abs(s.y_re + 1j * s.y_im - y).max() <= REL_D * scale
    for k, (cfo, phase, el) in enumerate(((700.0, 0.4, True), (-3000.0, -2.0, False), (0.0, 0.0, True))):
        out = np.full(13, np.nan, np.float32)
        out_el = np.full(4, np.nan, np.float32)
        have_h = np.zeros(1, np.bool_)
        K._measure_slot(k, first + PRE, cfo, phase, el, PR, fast, DESIGN.d1, DESIGN.cic, DESIGN.g4, LEAD, N, CHIPS,
                        WEIGHTS, s.zf, s.planes, s.y_re, s.y_im, s.h_re, s.h_im, have_h, s.rot_re, s.rot_im, s.d_re,
                        s.d_im, out, out_el)
        m = ref_measure(y, h, cfo, phase, el)
        assert bool(have_h[0]) is el
        o = out.astype(np.float64)
        tol = REL_D * scale * math.sqrt(N)  # n terms, each within REL_D * scale (random signs)
        for key, got in (("c_m1", o[0] + 1j * o[1]), ("c0", o[2] + 1j * o[3]), ("c_p1", o[4] + 1j * o[5])):
            assert abs(got - m[key]) <= tol, key
        assert abs(o[6] + 1j * o[7] - m["off"]) <= tol * 40  # weights up to ~40 in magnitude
        assert o[8] == pytest.approx(m["pw"], rel=REL_SUM)
        assert np.abs(s.d_re[k] + 1j * s.d_im[k] - m["d"]).max() <= REL_D * scale
        if el:
            assert abs(out_el[0] + 1j * out_el[1] - m["late"]) <= tol
            assert abs(out_el[2] + 1j * out_el[3] - m["early"]) <= tol
        else:
            assert np.isnan(out_el).all()  # untouched


# ---- the loops: random inputs ------------------------------------------------------------------------
@pytest.mark.parametrize("delay,cfo_hz,esn0_db,offset,cfo_err,rate_err", [
    (4.0, 1500.0, 0.0, 0.0, 2.0, 0.0),          # early/late discriminator (despread SNR below 1e4)
    (7.3, -4200.0, 15.0, 0.4, -5.0, 0.3),       # chip-spaced discriminator, code rate off
    (11.6, 250.0, -12.0, -1.2, 1.0, -0.2),      # weak: the loops move little
    (20.0, 9000.0, 25.0, 6.0, 3.0, 0.0),        # fresh start 6 samples late: re-timed
    (20.0, -800.0, -3.0, -7.0, 0.0, 0.0),       # fresh start 7 samples early, early/late pair
    (5.5, 300.0, math.inf, 0.0, 0.5, 0.0),      # clean waveform
], ids=["early-late", "chip-spaced-rate-off", "weak", "retimed-late", "retimed-early", "clean"])
def test_track_periods_matches_reference_random(rng, delay, cfo_hz, esn0_db, offset, cfo_err, rate_err):
    base = 3 * P // 2 - 5000  # the buffer starts mid-period, at a nonzero stream index
    x = signal(rng, 9, delay, cfo_hz, esn0_db)[base:]
    st0 = fresh_state(2 * P + delay + offset, cfo_hz + cfo_err, P + rate_err)
    count, res, st = check_against_reference(x, base, st0, slots=16)
    assert count == 6  # every period whose window fits the data
    assert res[:, K.RES_LOCKED].all() and res[:, K.RES_VALID].all()
    # the loops moved towards the truth (so they were exercised, not idle)
    assert abs(st[K.ST_CFO] - cfo_hz) < 0.5 * abs(cfo_err) + 0.01
    if esn0_db > -5:
        assert np.all(np.abs(res[:, K.RES_DELAY_CHIPS] * SPS - delay) < 0.5)
    if abs(offset) > 2:
        assert res[0, K.RES_START] == 2 * P + round(delay)  # re-timed onto the code start


def test_track_periods_non_default_parameters(rng):
    """Other gains, threshold and lost_after, a starting state mid-track (not fresh, loops
    running): the reference follows the parameter vector, not the defaults."""
    pr = PR.copy()
    pr[K.PR_DLL], pr[K.PR_DLL_RATE], pr[K.PR_FLL] = 0.9, 0.2, 0.8
    pr[K.PR_LOST_AFTER], pr[K.PR_GAIN_RX_DB] = 2, 10.0
    pr[K.PR_CHIP_DISC_SNR] = 1e3  # the chip-spaced pair from ~-6 dB up
    x = signal(rng, 8, 9.0, 2000.0, 0.0)
    st0 = fresh_state(2 * P + 9.4, 2003.0)
    st0[K.ST_FRESH] = 0.0
    st0[K.ST_LAST_START] = P + 9.0
    c0 = 3000.0 * np.exp(0.7j)
    st0[K.ST_LAST_C0_RE], st0[K.ST_LAST_C0_IM] = c0.real, c0.imag
    st0[K.ST_PHASE] = 1.0
    st0[K.ST_LAST_RHO] = 2e3
    check_against_reference(x, 0, st0, slots=16, pr=pr)


# ---- edge inputs -------------------------------------------------------------------------------------
def test_track_periods_nan_samples(rng):
    """A NaN sample in one period's window (and one in the overlap of two windows): those periods
    are reported invalid (NaN readings, not locked), counted, coasted through; the others match."""
    x = signal(rng, 9, 4.0, 1200.0, 10.0)
    x[3 * P + 30000] = np.nan              # inside period 3 only
    x[5 * P + 4 + 20] = complex(np.inf, 0)  # within period 4's tail and period 5's head
    st0 = fresh_state(P + 4.0, 1201.0)
    count, res, st = check_against_reference(x, 0, st0, slots=16)
    valid = res[:, K.RES_VALID].astype(bool)
    np.testing.assert_array_equal(res[:, K.RES_START], P * np.arange(1, count + 1) + 4)
    assert list(np.flatnonzero(~valid) + 1) == [3, 4, 5]
    assert np.isnan(res[~valid][:, K.RES_POWER_DB: K.RES_LOCKED]).all() and not res[~valid, K.RES_LOCKED].any()
    assert st[K.ST_INVALID] == 3 and st[K.ST_MISSES] == 0  # recovered at period 6


def test_track_periods_nan_everywhere_loses_lock():
    """All samples NaN: every period invalid; lost_after of them end the call."""
    x = np.full(10 * P, complex(np.nan, np.nan), np.complex64)
    count, res, st = check_against_reference(x, 0, fresh_state(P + 3.0, 0.0), slots=16)
    assert count == PR[K.PR_LOST_AFTER] and st[K.ST_MISSES] == count and not res[:, K.RES_VALID].any()


def test_track_periods_loss_of_lock(rng):
    """The signal stops after four periods (noise only): lost_after undetected periods later the
    call ends, on a row marked not locked."""
    x = signal(rng, 12, 6.0, -2500.0, 5.0)
    x[5 * P:] = (0.3 * (rng.standard_normal(x.size - 5 * P) + 1j * rng.standard_normal(x.size - 5 * P))).astype(
        np.complex64)
    count, res, st = check_against_reference(x, 0, fresh_state(P + 6.0, -2499.0), slots=16)
    lost = int(PR[K.PR_LOST_AFTER])
    assert count == 4 + lost
    np.testing.assert_array_equal(res[:, K.RES_LOCKED], [1.0] * (count - 1) + [0.0])
    assert st[K.ST_MISSES] == lost and res[:, K.RES_VALID].all()


def test_track_periods_zero_signal():
    """All-zero input: valid periods with no power (-inf dB power, NaN quality and SNR), never
    detected, so the lock is lost after lost_after periods; the loops do not move."""
    x = np.zeros(10 * P, np.complex64)
    st0 = fresh_state(P + 2.0, 100.0)
    count, res, st = check_against_reference(x, 0, st0, slots=16)
    assert count == PR[K.PR_LOST_AFTER]
    assert np.all(res[:, K.RES_POWER_DB] == -np.inf) and np.isnan(res[:, K.RES_QUALITY_DB]).all()
    assert np.isnan(res[:, K.RES_SNR_DB]).all() and st[K.ST_CFO] == 100.0 and st[K.ST_RATE] == P


def test_track_periods_code_jump_and_retime_that_does_not_fit(rng):
    """A code-phase jump of 6 samples mid-track at high SNR: the period is re-timed although the
    loops are not fresh (rho >= RETIME_SNR). And a fresh start 6 samples late whose re-timed
    window would begin before ``base``: not re-timed, the DLL pulls it in instead."""
    a = signal(rng, 9, 4.0, 800.0, 20.0)
    b = signal(rng, 9, 10.0, 800.0, 20.0)
    x = np.concatenate([a[: 4 * P + 4], b[4 * P + 4:]])
    count, res, _ = check_against_reference(x, 0, fresh_state(P + 4.0, 800.0), slots=16)
    np.testing.assert_array_equal(res[:4, K.RES_START], P * np.arange(1, 5) + np.array([4, 4, 4, 10]))
    base = P + 10 - PRE - SPS  # the earliest base the first window fits in
    count, res, st = check_against_reference(a[base:], base, fresh_state(P + 10.0, 800.0), slots=3)
    assert res[0, K.RES_START] == P + 10 and st[K.ST_FRESH] == 0
    assert abs(res[1, K.RES_START] - (2 * P + 4)) < 6  # on its way back


def test_track_periods_full_buffer_and_no_room(rng):
    """A result buffer of 3 rows stops the call at 3 periods with the state ready for the 4th; a
    window that does not fit (data too short, or starting before ``base``) writes nothing."""
    x = signal(rng, 9, 4.0, 500.0, 8.0)
    st0 = fresh_state(P + 4.0, 500.0)
    count, res, st = check_against_reference(x, 0, st0, slots=3)
    assert count == 3 and round(st[K.ST_T_PRED]) == 4 * P + 4
    for xx, base, t0 in ((x[: P + POST], 0, P + 4.0), (x, 0, float(PRE)), (x, 0, 8.5 * P)):
        st1 = fresh_state(t0, 500.0)
        count, res, _ = run_track(xx, base, base + xx.size, st1, 4)
        want_count, *_ = ref_track_periods(xx, base, base + xx.size, fresh_state(t0, 500.0), PR, 4)
        assert count == want_count == 0
        np.testing.assert_array_equal(st1, fresh_state(t0, 500.0))  # untouched


# ---- chunked -------------------------------------------------------------------------------------------
def test_track_periods_slot_by_slot_equals_all_at_once(rng):
    """One period per call (a one-row result buffer), the state carried, equals one call for all
    periods bit for bit (apart from RES_SLOT, the row index of the call); and both match the
    reference. Includes a re-timed first period and an invalid one."""
    x = signal(rng, 9, 12.0, 3000.0, 3.0)
    x[4 * P + 100] = np.nan
    st_once = fresh_state(P + 12.0 + 5.0, 2998.0)
    st_slots = st_once.copy()
    count, once, d_once = run_track(x, 0, x.size, st_once, 16)
    want_count, want, want_d, _ = ref_track_periods(x, 0, x.size, st_slots, PR, 16)
    assert count == want_count == 7
    assert_rows_match(once, want, d_once, want_d)
    rows, ds = [], []
    while True:
        c, r, d = run_track(x, 0, x.size, st_slots, 1)
        if not c:
            break
        rows.append(r[0])
        ds.append(d[0])
    rows = np.array(rows)
    assert np.all(rows[:, K.RES_SLOT] == 0)
    rows[:, K.RES_SLOT] = np.arange(len(rows))
    np.testing.assert_array_equal(rows, once)
    np.testing.assert_array_equal(np.array(ds), d_once)
    np.testing.assert_array_equal(st_slots, st_once)


def test_track_periods_data_chunks_equal_one_shot(rng):
    """The stream in chunks, each call on a buffer that keeps only the samples still needed (a new
    ``base``) and stopping where the data run out, equals one call over the whole stream."""
    x = signal(rng, 10, 9.0, -1700.0, 6.0)
    st_once = fresh_state(P + 9.0, -1700.5)
    st_chunks = st_once.copy()
    count, once, d_once = run_track(x, 0, x.size, st_once, 16)
    got, got_d = [], []
    ends = [P + POST + 10, 2 * P + 5, 2 * P + POST + 40, 5 * P + 123, x.size]
    for end in ends:
        first = int(math.floor(st_chunks[K.ST_T_PRED] + 0.5)) - PRE - 2 * SPS  # what the receiver keeps
        c, r, d = run_track(np.ascontiguousarray(x[first:end]), first, end, st_chunks, 16)
        got += list(r)
        got_d += list(d)
    got = np.array(got)
    assert count == len(got) == 8
    got[:, K.RES_SLOT] = once[:, K.RES_SLOT]  # row index within each call
    np.testing.assert_array_equal(got, once)
    np.testing.assert_array_equal(np.array(got_d), d_once)
    np.testing.assert_array_equal(st_chunks, st_once)
