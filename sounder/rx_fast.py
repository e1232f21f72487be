"""The fast receiver: foxhunt's own acquisition-and-tracking design for the PN sounder.

It reports the same ``power_db`` and ``quality_db`` as AERPAW's GNU Radio chain (same definitions,
same scale: the default waveform reads 37.8 dB at ``gain_rx_db=30`` on a clean channel), but it
does not lose lock at a few kHz of carrier offset or at low SNR, and it runs far faster.

Design (see README.md, "The fast receiver" for the formulas and measurements):

* **Matched filter at the chip rate only.** A second-order CIC decimates 2 MS/s to 4 samples per
  chip, then a 41-tap compensator, least-squares fitted so that the cascade equals the 161-tap RX
  root-raised-cosine (0.003 dB from it in SNR, 0.002 dB in power), is evaluated at the chip
  instants of the tracked code phase only: ~9 multiply-adds per input sample instead of 161.
* **Acquisition** (state ``search``): one PN period is filtered at two chip phases (0 and half a
  chip); its 4095-point FFT, shifted by whole bins (``chip_rate/4095 = 30.5 Hz``), times the
  code's conjugate spectrum and inverse-FFT'd gives the circular correlation at every code phase
  for every carrier bin within ``+-max_cfo_hz``. The cells are split into ``search_chunks`` x 2
  tasks, one task per period, so a sweep costs a bounded time per period. A cell whose
  ``|c|^2 / sum|y|^2`` exceeds ``ln(cells / pfa)`` is a detection; the carrier is then refined to
  a fraction of a Hz on the despread period.
* **Tracking** (state ``track``): period-synchronous, one numba call for up to 16 periods
  (``_kernels_fast.track_periods``). Each period's window starts at the tracked code start; the
  chip-rate samples are derotated by the carrier estimate and despread at lags -1, 0, +1 (and at
  +-1/2 chip from a second stage-2 pass, the early/late pair, unless the SNR is so high that the
  chip-spaced pair is as good). A delay-locked loop (second order: code phase and code rate, so
  sample-clock offsets are followed) steers the window, a frequency-locked loop updates the
  carrier from the phase advance of the peak between periods; both gains shrink with the
  period's SNR. ``lost_after`` consecutive periods under ``track_threshold_db`` send the receiver
  back to ``search``.
* **Measurements**: ``c(-1) + c(0) + c(+1)`` and the mean of AERPAW's off-peak window
  ``c[2000:3000]`` of the rolled vector (one dot product with precomputed weights), scaled so the
  numbers are AERPAW's; ``snr_db`` from the peak and the sample power (Es/N0: SNR in a noise
  bandwidth equal to the chip rate); ``cfo_hz``, fractional ``delay_chips``, ``locked``.
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass

import numpy as np
import scipy.fft

from . import _kernels_fast as K
from ._kernels_fast import (
    argmax_abs2, cic4_decimate, cic_decimate, deinterleave4, fir_poly4, period_kernel, shifted_products,
    track_periods,
)
from .config import SounderConfig
from .errors import ConfigError, InputError
from .measurement import Measurement
from .rrc import rrc_taps

__all__ = ["FastReceiver", "MatchedFilterDesign", "matched_filter_design"]

MEAN_LO, MEAN_HI = 2000, 3000  # AERPAW's window of the rolled vector (peak at index 2)
PEAK_INDEX = 2
LEAD = 2  # chip-rate samples computed on each side of a period (lags -1, +1 and a spare)
LOOP_SNR_REF = 10.0 ** 1.5  # post-correlation SNR at which the loops run at half their gains
CHIP_DISC_SNR = 1e4  # above this despread SNR (n * Es/N0) the chip-spaced discriminator is as good
RETIME_SNR = 100.0  # a period is re-run on time only when its code error is this clear (or fresh)
TRACK_BATCH = 16  # periods per call of the tracking kernel (rows of its scratch and results)


# ---------------------------------------------------------------------------------------------
# design: everything derived from the configuration, computed once per configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MatchedFilterDesign:
    """The two-stage decimating matched filter and the receiver's calibration tables.

    Attributes
    ----------
    d1 : int
        Stage-1 (CIC) decimation, ``sps // 4``.
    cic : numpy.ndarray
        Stage-1 taps (float32, the triangle ``box(d1) * box(d1)``).
    g : numpy.ndarray
        Stage-2 taps at 4 samples per chip (float32), padded with zeros to a multiple of 4.
    g4 : numpy.ndarray
        ``g`` in polyphase order, shape ``(4, len(g) // 4)``.
    offset : int
        The cascade's impulse response ``h_eff[n]`` approximates ``rrc[n - offset]``.
    h_eff : numpy.ndarray
        The cascade's impulse response at the input rate (float64).
    span : int
        ``len(h_eff)``: input samples behind one chip-rate output.
    kappa : float
        Calibration: AERPAW's ``|c[1]+c[2]+c[3]|`` over this filter's, on the clean waveform.
    cfo_grid_hz, cfo_gain : numpy.ndarray
        The matched filter's peak gain versus carrier offset (it runs before derotation).
    disc_eps, disc_value : numpy.ndarray
        The early/late discriminator ``Re((c(+1/2) - c(-1/2)) c(0)*) / |c(0)|^2`` versus the code
        phase error in chips (late positive), measured on the clean waveform at whole-sample delays.
    disc1_eps, disc1_value : numpy.ndarray
        The same with the chip-spaced lags ``c(+1) - c(-1)`` (used at high SNR, where it is as good
        and the half-chip filter pass can be skipped), over its monotonic range.
    """

    d1: int
    cic: np.ndarray
    g: np.ndarray
    g4: np.ndarray
    offset: int
    h_eff: np.ndarray
    span: int
    kappa: float
    cfo_grid_hz: np.ndarray
    cfo_gain: np.ndarray
    disc_eps: np.ndarray
    disc_value: np.ndarray
    disc1_eps: np.ndarray
    disc1_value: np.ndarray


def _fit_stage2(h: np.ndarray, cic: np.ndarray, d1: int) -> tuple[np.ndarray, int, np.ndarray]:
    """Least-squares stage-2 taps so that ``cic`` then ``g`` (at ``d1``) equals ``h``."""
    n_g = -(-(h.size + 2 * d1) // d1)  # long enough to cover h plus a little slack
    n_g += (-n_g) % 4
    span = d1 * (n_g - 1) + cic.size
    conv = np.zeros((span, n_g))
    for i in range(n_g):
        conv[d1 * i: d1 * i + cic.size, i] = cic
    best = None
    for offset in range(0, span - h.size + 1):
        target = np.zeros(span)
        target[offset: offset + h.size] = h
        g, *_ = np.linalg.lstsq(conv, target, rcond=None)
        err = float(np.sum((conv @ g - target) ** 2))
        if best is None or err < best[0] - 1e-18:
            best = (err, g, offset)
    _, g, offset = best
    return g, offset, conv @ g


@functools.lru_cache(maxsize=16)
def matched_filter_design(config: SounderConfig) -> MatchedFilterDesign:
    """The fast receiver's filter and calibration for *config* (cached per configuration)."""
    if config.sps % 4 or config.sps < 4:
        raise ConfigError(f"FastReceiver: sps={config.sps} must be a multiple of 4 (the matched filter "
                          "runs at 4 samples per chip)")
    if config.n_chips <= MEAN_HI:
        raise ConfigError(f"FastReceiver: AERPAW's quality window c[{MEAN_LO}:{MEAN_HI}] needs more than {MEAN_HI} "
                          f"chips per period, got {config.n_chips} (pn_degree={config.pn_degree})")
    d1 = config.sps // 4
    h = rrc_taps(1.0, config.sample_rate_hz, config.chip_rate_hz, config.rolloff, config.ntaps)
    box = np.ones(d1)
    cic = np.convolve(box, box)
    g, offset, h_eff = _fit_stage2(h, cic, d1)
    g32 = g.astype(np.float32)
    g4 = np.ascontiguousarray(g32.reshape(-1, 4).T)
    design = MatchedFilterDesign(
        d1=d1, cic=cic.astype(np.float32), g=g32, g4=g4, offset=offset, h_eff=h_eff, span=h_eff.size,
        kappa=1.0, cfo_grid_hz=np.zeros(1), cfo_gain=np.ones(1), disc_eps=np.zeros(1), disc_value=np.zeros(1),
        disc1_eps=np.zeros(1), disc1_value=np.zeros(1))
    return _calibrate(config, design, h)


def _calibrate(config: SounderConfig, design: MatchedFilterDesign, h: np.ndarray) -> MatchedFilterDesign:
    """Scale, carrier-offset gain and discriminator tables, from the clean transmitted waveform."""
    from .tx import waveform_period

    n = config.n_chips
    p = config.period_samples
    sps = config.sps
    period = waveform_period(config)
    chips = config.chips().astype(np.float64)
    # AERPAW's number: exact RRC (circular: the waveform is periodic), chip instants, roll, sum.
    spec = np.fft.fft(period.astype(np.complex128)) * np.fft.fft(np.r_[h, np.zeros(p - h.size)])
    y_exact = np.fft.ifft(spec)[(h.size - 1) % sps::sps][:n]
    shift = (h.size - 1) // sps
    y_exact = np.roll(y_exact, -shift)  # chip j's peak at index j
    c_exact = np.fft.ifft(np.fft.fft(y_exact) * np.conj(np.fft.fft(chips)))
    exact = abs(c_exact[-1] + c_exact[0] + c_exact[1])

    tile = np.tile(period, 3)
    base = FastPeriodEngine(config, design)
    sums = base.run(tile, p, 0.0)
    mine = abs(sums.c_m1 + sums.c0 + sums.c_p1)
    kappa = exact / mine

    # Discriminator versus code-phase error (whole-sample delays of the periodic waveform).
    reach = (3 * sps) // 4
    shifts = np.arange(-reach, reach + 1)
    disc = np.empty(shifts.size)
    disc1 = np.empty(shifts.size)
    for i, k in enumerate(shifts):
        s = base.run(np.roll(tile, int(k)), p, 0.0)
        disc[i] = s.discriminator()
        disc1[i] = s.discriminator_chip()
    if not np.all(np.diff(disc) > 0):
        raise ConfigError("FastReceiver: the early/late discriminator is not monotonic for this waveform")
    mono = _monotonic_core(disc1)
    # Matched-filter gain versus carrier offset: the filter runs before derotation, so a chip
    # pulse p offset by f reaches the chip instant as sum_n h_eff[n] p[n - offset] exp(j 2 pi f n / fs).
    pulse = rrc_taps(sps, config.sample_rate_hz, config.chip_rate_hz, config.rolloff, config.ntaps)
    aligned = np.zeros(design.span)
    take = min(pulse.size, design.span - design.offset)
    aligned[design.offset: design.offset + take] = pulse[:take]
    grid = np.linspace(-25e3, 25e3, 101)
    steer = np.exp(2j * np.pi * np.outer(grid, np.arange(design.span)) / config.sample_rate_hz)
    resp = steer @ (design.h_eff * aligned)
    gain = np.abs(resp) / abs(np.sum(design.h_eff * aligned))
    return MatchedFilterDesign(
        d1=design.d1, cic=design.cic, g=design.g, g4=design.g4, offset=design.offset, h_eff=design.h_eff,
        span=design.span, kappa=float(kappa), cfo_grid_hz=grid, cfo_gain=gain,
        disc_eps=shifts / sps, disc_value=disc, disc1_eps=shifts[mono] / sps, disc1_value=disc1[mono])


def _monotonic_core(values: np.ndarray) -> np.ndarray:
    """Indices of the longest strictly increasing run of *values* through its middle."""
    mid = values.size // 2
    lo = mid
    while lo > 0 and values[lo - 1] < values[lo]:
        lo -= 1
    hi = mid
    while hi < values.size - 1 and values[hi + 1] > values[hi]:
        hi += 1
    return np.arange(lo, hi + 1)


# ---------------------------------------------------------------------------------------------
# one period through the matched filter and the despreader
# ---------------------------------------------------------------------------------------------
@dataclass
class PeriodSums:
    """What :meth:`FastPeriodEngine.run` returns for one period (unscaled, complex)."""

    c_m1: complex
    c0: complex
    c_p1: complex
    off_sum: complex
    power_sum: float
    c0_first: complex
    c0_second: complex
    c_late: complex
    c_early: complex

    def discriminator(self) -> float:
        """Early/late discriminator ``Re((c(+1/2) - c(-1/2)) conj(c(0))) / |c(0)|^2``."""
        den = abs(self.c0) ** 2
        if not den > 0:
            return 0.0
        return float(((self.c_late - self.c_early) * self.c0.conjugate()).real / den)

    def discriminator_chip(self) -> float:
        """The chip-spaced discriminator ``Re((c(+1) - c(-1)) conj(c(0))) / |c(0)|^2``."""
        den = abs(self.c0) ** 2
        if not den > 0:
            return 0.0
        return float(((self.c_p1 - self.c_m1) * self.c0.conjugate()).real / den)


class FastPeriodEngine:
    """Matched filter + despreader for one period window; owns the scratch buffers.

    ``run(x, code_start, cfo_hz, phase_rad)`` needs ``x[code_start - pre : code_start + post]``
    (see :attr:`pre`, :attr:`post`); the chip-rate samples of chip ``j`` (``-LEAD <= j < n +
    LEAD``) are those of the code period starting at sample ``code_start``.
    """

    def __init__(self, config: SounderConfig, design: MatchedFilterDesign) -> None:
        self.config = config
        self.design = design
        n = config.n_chips
        self.n = n
        self.n_y = n + 2 * LEAD
        nq = design.g4.shape[1]
        self.n_rows = self.n_y + nq  # one spare row for the half-chip-late samples
        self.n_z = 4 * self.n_rows
        self.pre = design.offset + config.sps * LEAD
        # last input sample read: start + d1*(n_z - 1) + len(cic) - 1, start = code_start - pre
        self.post = design.d1 * (self.n_z - 1) + design.cic.size - self.pre
        self._zf = np.empty(2 * self.n_z, dtype=np.float32)
        self._planes = np.empty((2, 4, self.n_rows), dtype=np.float32)
        self._y_re = np.empty(self.n_y, dtype=np.float32)
        self._y_im = np.empty(self.n_y, dtype=np.float32)
        self._h_re = np.empty(self.n_y, dtype=np.float32)
        self._h_im = np.empty(self.n_y, dtype=np.float32)
        self._out_el = np.empty(4, dtype=np.float32)
        self._rot_re = np.empty(self.n_y, dtype=np.float32)
        self._rot_im = np.empty(self.n_y, dtype=np.float32)
        self.d_re = np.empty(self.n_y, dtype=np.float32)
        self.d_im = np.empty(self.n_y, dtype=np.float32)
        self._out = np.empty(13, dtype=np.float32)
        self.chips = np.ascontiguousarray(config.chips(), dtype=np.float32)
        self.weights = off_peak_weights(config.chips()).astype(np.float32)
        self._fast_cic = design.d1 == 4 and np.array_equal(design.cic, [1, 2, 3, 4, 3, 2, 1])

    def chip_rate(self, xf: np.ndarray, start: int, n_out: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Matched-filter outputs at chip instants ``start + offset + sps*j`` (re, im views).

        *xf* is the float32 view of the samples; ``n_out`` defaults to ``n + 2*LEAD``.
        """
        n_out = self.n_y if n_out is None else n_out
        d = self.design
        if self._fast_cic:
            cic4_decimate(xf, start, self.n_z, self._zf)
        else:
            cic_decimate(xf, start, d.d1, d.cic, self.n_z, self._zf)
        deinterleave4(self._zf, self.n_rows, self._planes)
        fir_poly4(self._planes, d.g4, 0, n_out, self._y_re, self._y_im)
        return self._y_re[:n_out], self._y_im[:n_out]

    def run(self, x: np.ndarray, code_start: int, cfo_hz: float, phase_rad: float = 0.0,
            early_late: bool = True) -> PeriodSums:
        """Filter, derotate and despread the period starting at sample index *code_start* of *x*.

        Without *early_late* the half-chip correlations are NaN (and cost nothing)."""
        cfg = self.config
        d = self.design
        step = -2.0 * math.pi * cfo_hz * cfg.sps / cfg.sample_rate_hz
        ph = -phase_rad - LEAD * step  # the phasor of chip -LEAD
        period_kernel(x.view(np.float32), code_start - self.pre, self._fast_cic, d.d1, d.cic, d.g4, LEAD, self.n,
                      self.chips, self.weights, math.cos(ph), math.sin(ph), math.cos(step), math.sin(step),
                      bool(early_late), self._zf, self._planes, self._y_re, self._y_im, self._h_re, self._h_im,
                      self._rot_re, self._rot_im, self.d_re, self.d_im, self._out, self._out_el)
        o = self._out.astype(np.float64)
        e = self._out_el.astype(np.float64)
        half = complex(math.cos(0.5 * step), math.sin(0.5 * step))  # the half chip's carrier phase
        return PeriodSums(c_m1=complex(o[0], o[1]), c0=complex(o[2], o[3]), c_p1=complex(o[4], o[5]),
                          off_sum=complex(o[6], o[7]), power_sum=float(o[8]),
                          c0_first=complex(o[9], o[10]), c0_second=complex(o[11], o[12]),
                          c_late=complex(e[0], e[1]) * half, c_early=complex(e[2], e[3]) * half)


def off_peak_weights(chips: np.ndarray, lo: int = MEAN_LO, hi: int = MEAN_HI,
                     peak_index: int = PEAK_INDEX) -> np.ndarray:
    """Weights ``w`` with ``sum_d c(d) = sum_i w[i] y[i]`` over AERPAW's off-peak window.

    The rolled vector's index ``k`` is lag ``k - peak_index`` from the peak, so ``c[lo:hi]`` are
    lags ``lo - peak_index .. hi - 1 - peak_index``; with the circular correlation
    ``c(d) = sum_j s[j] y[(j + d) mod n]`` the window sum is ``sum_i y[i] sum_d s[(i - d) mod n]``.
    """
    s = np.asarray(chips, dtype=np.int64)
    n = s.size
    lags = np.arange(lo - peak_index, hi - peak_index)
    csum = np.concatenate(([0], np.cumsum(np.tile(s, 3))))
    i = np.arange(n)
    # sum over d in [d_lo, d_hi] of s[(i - d) mod n] = sum of s over indices i - d_hi .. i - d_lo
    first = i - lags[-1] + 2 * n
    last = i - lags[0] + 2 * n
    return (csum[last + 1] - csum[first]).astype(np.float64)


# ---------------------------------------------------------------------------------------------
# the streaming receiver
# ---------------------------------------------------------------------------------------------
_SEARCH, _TRACK = "search", "track"


class FastReceiver:
    """Streaming acquisition-and-tracking receiver for the PN sounder (``Receiver(mode="fast")``).

    Parameters
    ----------
    config : SounderConfig
        Waveform parameters (``sps`` must be a multiple of 4).
    gain_rx_db : float
        Subtracted from the correlation peak to give ``power_db`` (AERPAW's scale).
    return_cir : bool
        Attach each period's correlation profile (complex64, ``n_chips`` values, rolled so the
        peak sits at index 2, AERPAW's scale) to its measurement.
    max_cfo_hz : float or None
        Carrier offsets searched during acquisition: ``+-max_cfo_hz``, below ``chip_rate / 4``
        (the search's carrier bins wrap beyond it). ``None`` (the default) is
        ``min(12 kHz, 0.95 * chip_rate / 4)``: 12 kHz at chip rates from 50.53 kchip/s up (808.4 kS/s
        at 16 samples per chip; AERPAW's 125 kchip/s included), 0.95 * chip_rate / 4 below.
    search_chunks : int
        The carrier bins of a sweep are split into this many chunks; a sweep is
        ``2 * search_chunks`` periods (two chip phases), each costing ``1 / (2*search_chunks)``
        of a full search.
    pfa : float
        False-alarm probability of one acquisition sweep on noise alone.
    track_threshold_db : float
        A tracked period counts as detected when ``|c(0)|^2 / sum|y|^2`` (the post-correlation
        SNR) is at least this.
    lost_after : int
        Consecutive undetected periods after which the receiver returns to acquisition.
    fll_gain, dll_gain, dll_rate_gain : float
        Loop gains: carrier frequency, code phase and code rate (per period).
    """

    def __init__(self, config: SounderConfig = SounderConfig(), gain_rx_db: float = 30.0,
                 return_cir: bool = False, *, max_cfo_hz: float | None = None, search_chunks: int = 2,
                 pfa: float = 1e-3, track_threshold_db: float = 9.5, lost_after: int = 4,
                 fll_gain: float = 0.3, dll_gain: float = 0.5, dll_rate_gain: float = 0.05) -> None:
        if not isinstance(config, SounderConfig):
            raise ConfigError(f"FastReceiver: config must be a SounderConfig, got {type(config).__name__}")
        # each option's type first (a str, None or bool is no number), then its range, so bad
        # input is a ConfigError naming the option and not a TypeError from the comparison
        real, integer = "a finite number", "an integer"
        cfo_bound = config.chip_rate_hz / 4
        if max_cfo_hz is None:
            max_cfo_hz = min(12e3, 0.95 * cfo_bound)
        checks = (
            ("gain_rx_db", gain_rx_db, real, lambda v: True),
            ("max_cfo_hz", max_cfo_hz, real, lambda v: 0 <= v < cfo_bound),
            ("search_chunks", search_chunks, integer, lambda v: v >= 1),
            ("pfa", pfa, real, lambda v: 0 < v < 1),
            ("track_threshold_db", track_threshold_db, real, lambda v: True),
            ("lost_after", lost_after, integer, lambda v: v >= 1),
            ("fll_gain", fll_gain, real, lambda v: 0 <= v <= 1),
            ("dll_gain", dll_gain, real, lambda v: 0 <= v <= 1),
            ("dll_rate_gain", dll_rate_gain, real, lambda v: 0 <= v <= 0.5),
        )
        for name, value, kind, in_range in checks:
            if kind is integer:
                ok_type = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
            else:
                ok_type = (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
                           and math.isfinite(value))
            if not ok_type:
                raise ConfigError(f"FastReceiver: {name}={value!r} must be {kind}")
            if not in_range(value):
                if name == "max_cfo_hz":
                    raise ConfigError(
                        f"FastReceiver: max_cfo_hz={value!r} is out of range: it must be >= 0 and below "
                        f"chip_rate/4 = {cfo_bound:g} Hz (chip rate {config.chip_rate_hz:g} chip/s = "
                        f"sample_rate_hz {config.sample_rate_hz:g} / sps {config.sps})")
                raise ConfigError(f"FastReceiver: {name}={value!r} is out of range")
        self.config = config
        self.gain_rx_db = float(gain_rx_db)
        self.return_cir = bool(return_cir)
        self.max_cfo_hz = float(max_cfo_hz)
        self.pfa = float(pfa)
        self.track_threshold = 10.0 ** (track_threshold_db / 10.0)
        self.lost_after = int(lost_after)
        self.fll_gain = float(fll_gain)
        self.dll_gain = float(dll_gain)
        self.dll_rate_gain = float(dll_rate_gain)

        self.design = matched_filter_design(config)
        self._engine = FastPeriodEngine(config, self.design)
        n = config.n_chips
        self._n = n
        self._p = config.period_samples
        self._fs = config.sample_rate_hz
        self._bin_hz = config.chip_rate_hz / n
        self._chips_spec = np.conj(scipy.fft.fft(config.chips().astype(np.complex64))).astype(np.complex64)
        self._chips64 = config.chips().astype(np.float64)
        n_bins = int(math.floor(self.max_cfo_hz / self._bin_hz))
        self._bins = np.arange(-n_bins, n_bins + 1)
        self._n_chunks = int(min(search_chunks, self._bins.size))
        self._phases = (0, config.sps // 2)
        cells = len(self._phases) * self._bins.size * n
        self.acq_threshold = math.log(cells / self.pfa)
        self._acq_scratch = np.zeros((64, n), dtype=np.complex64)  # carrier bins per inverse-FFT batch
        self._pre = max(self._engine.pre, self.design.offset) + config.sps
        self._post = self._engine.post + config.sps
        # the longest stretch of input one period needs, and the history kept between chunks
        # (samples before the stream start read as zeros)
        self._span = self._pre + self._p + self._post + 4 * config.sps
        self._hist = _History(2 * self._span, base=-(self._pre + config.sps))
        self.sample_index = 0
        self._period = 0
        self._state = _SEARCH
        self._search_pos = 0
        self._task = 0
        self._centre_bin = 0
        self.invalid_periods = 0
        self.acquisitions = 0
        self._st = np.zeros(K.ST_SIZE)
        self._params = np.zeros(K.PR_SIZE)
        pr = self._params
        pr[K.PR_DLL], pr[K.PR_DLL_RATE], pr[K.PR_FLL] = self.dll_gain, self.dll_rate_gain, self.fll_gain
        pr[K.PR_TRACK_THR], pr[K.PR_LOST_AFTER] = self.track_threshold, self.lost_after
        pr[K.PR_LOOP_SNR_REF], pr[K.PR_RETIME_SNR], pr[K.PR_CHIP_DISC_SNR] = LOOP_SNR_REF, RETIME_SNR, CHIP_DISC_SNR
        pr[K.PR_KAPPA], pr[K.PR_FS], pr[K.PR_SPS] = self.design.kappa, self._fs, config.sps
        pr[K.PR_PRE], pr[K.PR_POST] = self._engine.pre, self._engine.post
        pr[K.PR_GAIN_RX_DB], pr[K.PR_MEAN_LEN] = self.gain_rx_db, MEAN_HI - MEAN_LO
        # scratch of the tracking kernel: one period's filter buffers, and a row of despread
        # samples per period of a call (for the CIR)
        slots = TRACK_BATCH
        eng = self._engine
        self._zf = np.zeros(2 * eng.n_z, dtype=np.float32)
        self._planes = np.zeros((2, 4, eng.n_rows), dtype=np.float32)
        self._y_re, self._y_im, self._h_re, self._h_im = (np.zeros(eng.n_y, dtype=np.float32) for _ in range(4))
        self._d_re, self._d_im = (np.zeros((slots, eng.n_y), dtype=np.float32) for _ in range(2))
        self._rot_re = np.zeros(eng.n_y, dtype=np.float32)
        self._rot_im = np.zeros(eng.n_y, dtype=np.float32)
        self._res = np.zeros((slots, K.RES_SIZE))
        self._reset_track()

    # ---- small helpers --------------------------------------------------------------------
    def _reset_track(self, code_start: float = 0.0, cfo_hz: float = 0.0) -> None:
        """Start the loops at *code_start* (samples) and *cfo_hz* (after an acquisition)."""
        st = self._st
        st[:] = 0.0
        st[K.ST_T_PRED] = code_start       # predicted code start (samples)
        st[K.ST_RATE] = float(self._p)     # samples per code period (follows the sample clock)
        st[K.ST_CFO] = cfo_hz              # carrier estimate (Hz)
        st[K.ST_LAST_CFO] = cfo_hz
        st[K.ST_LAST_START] = np.nan       # no tracked period yet
        st[K.ST_LAST_C0_RE] = np.nan
        st[K.ST_LAST_C0_IM] = np.nan
        st[K.ST_FRESH] = 1.0               # the first period after an acquisition may be re-timed
        st[K.ST_INVALID] = self.invalid_periods

    @property
    def state(self) -> str:
        """``"search"`` (acquiring) or ``"track"``."""
        return self._state

    @property
    def locked(self) -> bool:
        """Whether the receiver is tracking the sequence."""
        return self._state == _TRACK

    @property
    def cfo_hz(self) -> float:
        """The current carrier-offset estimate (Hz)."""
        return float(self._st[K.ST_CFO])

    def _mf_gain(self, cfo_hz: float) -> float:
        d = self.design
        return _interp(cfo_hz, d.cfo_grid_hz, d.cfo_gain)

    def _db(self, value: float) -> float:
        return 20.0 * math.log10(value) if value > 0 else -math.inf

    # ---- acquisition ------------------------------------------------------------------------
    def _search_bins(self) -> np.ndarray:
        """This task's carrier bins: the sweep's bins ordered by distance from the centre bin."""
        order = self._bins[np.argsort(np.abs(self._bins - self._centre_bin), kind="stable")]
        chunk = self._task // len(self._phases)
        return np.array_split(order, self._n_chunks)[chunk]

    def _search(self, x: np.ndarray, base: int, block: int) -> Measurement | None:
        """Run one acquisition task on the block starting at stream index *block* (``x[0]`` is
        stream index *base*).

        Returns the block's measurement, unlocked, or ``None`` when it detects the code: the
        receiver then tracks from the code start found, ``phase + sps*lag`` samples after
        *block*. When that is more than half a period in, the code period that lay mostly in
        the block is not reported (one period missing from the timeline at each acquisition;
        the search's reading of it, at the detected bin before the carrier is refined, is
        0-4 dB low, and reporting it as such made the IQ missions worse: README, sounder). A
        block with a non-finite sample among those the search reads is a NaN measurement,
        counted in ``invalid_periods``.
        """
        eng = self._engine
        n = self._n
        i0 = block - base
        phase = self._phases[self._task % len(self._phases)]
        # exactly the samples chip_rate() reads: the CIC's n_z outputs from this start
        first = i0 + phase - self.design.offset
        window = x[first: first + eng.pre + eng.post]
        if not np.all(np.isfinite(window)):
            self.invalid_periods += 1
            self._next_task()
            return self._invalid_measurement(block)
        xf = x.view(np.float32)
        y_re, y_im = eng.chip_rate(xf, first, n)
        y = (y_re + 1j * y_im).astype(np.complex64)
        power_sum = float(np.vdot(y, y).real)
        spec = scipy.fft.fft(y)
        bins = self._search_bins()
        stat, best_bin, best_lag = 0.0, 0, 0
        if power_sum > 0:
            scratch = self._acq_scratch
            for first_bin in range(0, bins.size, scratch.shape[0]):
                part = bins[first_bin: first_bin + scratch.shape[0]]
                shifted_products(spec, self._chips_spec, part, scratch)
                rows = scratch[: part.size]
                rows[...] = scipy.fft.ifft(rows, axis=1, overwrite_x=True)
                r, lag, peak = argmax_abs2(scratch, part.size)
                if peak / power_sum > stat:
                    stat = float(peak / power_sum)
                    best_bin, best_lag = int(part[r]), int(lag)
        if stat >= self.acq_threshold:
            cfo = self._refine_cfo(y, best_bin, best_lag)
            code_start = block + phase + self.config.sps * best_lag
            self._state = _TRACK
            self._reset_track(float(code_start), cfo)
            self._task = 0
            self.acquisitions += 1
            return None
        m = self._unlocked_measurement(block, spec, power_sum)
        self._next_task()
        return m

    def _next_task(self) -> None:
        self._task = (self._task + 1) % (len(self._phases) * self._n_chunks)

    def _refine_cfo(self, y: np.ndarray, bin_: int, lag: int) -> float:
        """Carrier estimate to a fraction of a Hz: the peak of the despread period's spectrum.

        The period is despread in time order (sample ``k`` carries chip ``(k - lag) mod n``), so
        a residual frequency is a clean ramp across it.
        """
        n = self._n
        k = np.arange(n)
        despread = y * np.roll(self._chips64, lag) * np.exp(-2j * np.pi * bin_ * k / n)
        # zero-padded spectrum: 16 points per bin over +-0.75 bin, then a parabola through the peak
        over = 16
        spec = np.abs(scipy.fft.fft(despread, over * n))
        reach = int(0.75 * over)
        near = np.concatenate((spec[-reach:], spec[: reach + 1]))  # offsets -reach .. +reach
        i = int(np.argmax(near))
        delta = (i - reach) / over
        if 0 < i < near.size - 1:
            a, b, c = near[i - 1], near[i], near[i + 1]
            den = a - 2 * b + c
            if den < 0:
                delta += 0.5 * (a - c) / den / over
        return float((bin_ + delta) * self._bin_hz)

    def _unlocked_measurement(self, block: int, spec: np.ndarray, power_sum: float) -> Measurement:
        """AERPAW's reading of an unlocked period: the argmax over code phases at the current bin."""
        bin_ = int(np.clip(self._centre_bin, self._bins[0], self._bins[-1]))
        corr = scipy.fft.ifft(np.roll(spec, -bin_) * self._chips_spec)
        arg = int(np.argmax(np.abs(corr)))
        kappa = self.design.kappa / self._mf_gain(bin_ * self._bin_hz)
        rolled = np.roll(corr, PEAK_INDEX - arg) * kappa
        peak = abs(rolled[PEAK_INDEX - 1] + rolled[PEAK_INDEX] + rolled[PEAK_INDEX + 1])
        mean = abs(rolled[MEAN_LO:MEAN_HI].mean())
        cir = rolled.astype(np.complex64) if self.return_cir else None
        return self._emit(block, self._db(peak) - self.gain_rx_db, self._db(peak) - self._db(mean), math.nan,
                          math.nan, math.nan, False, cir)

    def _invalid_measurement(self, start: int) -> Measurement:
        return self._emit(start, math.nan, math.nan, math.nan, math.nan, math.nan, False, None)

    def _emit(self, start, power_db, quality_db, snr_db, cfo_hz, delay_chips, locked, cir) -> Measurement:
        m = Measurement(period=self._period, sample_index=int(start), t_s=start / self._fs,
                        power_db=float(power_db), quality_db=float(quality_db), snr_db=float(snr_db),
                        cfo_hz=float(cfo_hz), delay_chips=float(delay_chips), locked=bool(locked), cir=cir)
        self._period += 1
        return m

    # ---- tracking ---------------------------------------------------------------------------
    def _track(self, x: np.ndarray, base: int) -> list[Measurement]:
        """Track as many periods as the data in ``x`` (``x[0]`` is stream index *base*) allow."""
        eng = self._engine
        d = self.design
        res = self._res
        count = track_periods(
            x.view(np.float32), base, base + x.size, self._st, self._params, eng._fast_cic, d.d1, d.cic, d.g4,
            LEAD, self._n, eng.chips, eng.weights, d.cfo_grid_hz, d.cfo_gain, d.disc_value, d.disc_eps,
            d.disc1_value, d.disc1_eps, self._zf, self._planes, self._y_re, self._y_im, self._h_re, self._h_im,
            self._rot_re, self._rot_im, self._d_re, self._d_im, res)
        out = []
        for k in range(count):
            row = res[k]
            start = int(row[K.RES_START])
            cir = None
            if self.return_cir and row[K.RES_VALID]:
                slot = int(row[K.RES_SLOT])
                kappa = d.kappa / self._mf_gain(row[K.RES_CFO_HZ])
                cir = self._cir(self._d_re[slot, LEAD: LEAD + self._n], self._d_im[slot, LEAD: LEAD + self._n],
                                kappa)
            out.append(self._emit(start, row[K.RES_POWER_DB], row[K.RES_QUALITY_DB], row[K.RES_SNR_DB],
                                  row[K.RES_CFO_HZ], row[K.RES_DELAY_CHIPS], bool(row[K.RES_LOCKED]), cir))
        # RES_LOCKED = 0 also marks a non-finite period the loops coast through; lock is lost only
        # when the kernel stopped on its lost_after-th consecutive miss, which is then its last row
        if count and self._st[K.ST_MISSES] >= self.lost_after:
            self._lose(int(res[count - 1, K.RES_START]))
        self.invalid_periods = int(self._st[K.ST_INVALID])
        return out

    def _lose(self, start: int) -> None:
        self._state = _SEARCH
        self._search_pos = start + self._p
        self._centre_bin = int(round(self._st[K.ST_CFO] / self._bin_hz))
        self._task = 0

    def _cir(self, d_re: np.ndarray, d_im: np.ndarray, kappa: float) -> np.ndarray:
        d = (d_re + 1j * d_im).astype(np.complex64)
        corr = scipy.fft.ifft(scipy.fft.fft(d) * self._chips_spec)
        return (np.roll(corr, PEAK_INDEX) * kappa).astype(np.complex64)

    # ---- streaming ----------------------------------------------------------------------------
    def _window(self) -> tuple[int, int]:
        """Stream indices ``[first, end)`` the next period needs."""
        sps = self.config.sps
        if self._state == _TRACK:
            start = int(math.floor(self._st[K.ST_T_PRED] + 0.5))
            return start - self._pre - sps, start + self._post + sps  # re-timing may move half a chip
        # an acquisition may put the first tracked period's code start anywhere from search_pos
        return self._search_pos - self._pre - sps, self._search_pos + self._p + self._post

    def _run(self, x: np.ndarray, base: int, out: list[Measurement]) -> None:
        """Process every period whose window lies inside ``x`` (stream indices ``base ..``)."""
        end = base + x.size
        while True:
            first, last = self._window()
            if last > end:
                return
            if first < base:  # cannot happen with the margins kept; never stall on it
                self._state = _SEARCH
                self._search_pos = base + self._pre + self.config.sps
                continue
            if self._state == _TRACK:
                out.extend(self._track(x, base))
            else:
                m = self._search(x, base, self._search_pos)
                if m is not None:
                    out.append(m)
                    self._search_pos += self._p

    def process(self, iq: np.ndarray) -> list[Measurement]:
        """Feed the next chunk (any size, complex64); return the periods it completed.

        Periods that straddle chunk boundaries run on a small reusable history buffer; periods
        wholly inside a large chunk run on the chunk itself (no copy).
        """
        iq = np.asarray(iq)
        if iq.ndim != 1:
            raise InputError(f"FastReceiver.process: expected a 1-D complex array, got shape {iq.shape}")
        if not np.iscomplexobj(iq):
            raise InputError(f"FastReceiver.process: expected complex samples, got {iq.dtype}")
        iq = np.ascontiguousarray(iq, dtype=np.complex64)
        iq0 = self.sample_index
        self.sample_index += iq.size
        hist = self._hist
        out: list[Measurement] = []
        head = min(iq.size, self._span)
        hist.append(iq[:head])
        self._run(hist.view(), hist.base, out)
        if head < iq.size:
            self._run(iq, iq0, out)
            keep_from = self._window()[0]
            if keep_from >= iq0:
                hist.reset(keep_from, iq[keep_from - iq0:])
            else:
                hist.append(iq[head:])
                hist.discard_before(keep_from)
        else:
            hist.discard_before(self._window()[0])
        return out


class _History:
    """Stream samples ``[base, base + fill)`` kept between chunks, in two reusable buffers.

    Appending copies only the new samples; dropping consumed ones copies the rest into the
    other buffer and swaps (no allocation once the buffers are big enough).
    """

    def __init__(self, capacity: int, base: int) -> None:
        self._data = np.zeros(capacity, dtype=np.complex64)
        self._spare = np.zeros(capacity, dtype=np.complex64)
        self.base = int(base)
        self.fill = -self.base  # zeros standing for the samples before the stream start

    @property
    def end(self) -> int:
        return self.base + self.fill

    def view(self) -> np.ndarray:
        return self._data[: self.fill]

    def _reserve(self, size: int) -> None:
        if size > self._data.size:
            grown = np.zeros(max(size, 2 * self._data.size), dtype=np.complex64)
            grown[: self.fill] = self._data[: self.fill]
            self._data = grown
            self._spare = np.zeros(grown.size, dtype=np.complex64)

    def append(self, samples: np.ndarray) -> None:
        self._reserve(self.fill + samples.size)
        self._data[self.fill: self.fill + samples.size] = samples
        self.fill += samples.size

    def discard_before(self, index: int) -> None:
        k = min(max(int(index) - self.base, 0), self.fill)
        if k:
            keep = self.fill - k
            if self._spare.size < self._data.size:
                self._spare = np.zeros(self._data.size, dtype=np.complex64)
            self._spare[:keep] = self._data[k: self.fill]
            self._data, self._spare = self._spare, self._data
            self.fill = keep
            self.base += k

    def reset(self, base: int, samples: np.ndarray) -> None:
        self.fill = 0
        self._reserve(samples.size)
        self._data[: samples.size] = samples
        self.fill = samples.size
        self.base = int(base)


def _interp(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """``numpy.interp`` for one scalar on a small increasing table, without array overhead."""
    i = int(np.searchsorted(xp, x))
    if i <= 0:
        return float(fp[0])
    if i >= xp.size:
        return float(fp[-1])
    x0, x1 = xp[i - 1], xp[i]
    t = (x - x0) / (x1 - x0)
    return float(fp[i - 1] + t * (fp[i] - fp[i - 1]))
