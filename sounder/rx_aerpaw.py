"""The faithful receiver: AERPAW's GNU Radio RX flowgraph, block for block, as a streaming object.

The chain (GNU Radio 3.10 semantics, checked against Debian's GNU Radio in
``tests/test_sounder_gr_interop.py``):

1. ``fll_band_edge_cc(sps, rolloff, 33, 2*pi/sps/100)``; its ``history = filter_size + 1``
   means its output is the input delayed by ``filter_size`` samples (GNU Radio feeds zeros first).
2. ``fir_filter_ccf(1, rrc_taps(1, fs, chip_rate, rolloff, ntaps))``.
3. ``keep_one_in_n(sps)``: keeps samples ``sps-1, 2*sps-1, ...`` (no timing recovery).
4. ``costas_loop_cc(0.5, 2)``.
5. ``fft_filter_ccc(1, reversed chips)``: a causal correlator, then ``stream_to_vector(N)``.
6. Per vector: roll so ``argmax|c|`` sits at index 2; ``power_db = 20*log10|c[1]+c[2]+c[3]| -
   gain_rx_db``; ``quality_db = 20*log10|c[1]+c[2]+c[3]| - 20*log10|mean(c[2000:3000])|``.

Vector ``k`` is complete after ``(k+1) * period_samples`` input samples (the FLL's 33-sample
delay counted), so this receiver emits one :class:`~sounder.measurement.Measurement` per
input period at exactly the input sample where the flowgraph emits it.

Non-finite input (NaN, inf) is where this receiver departs from GNU Radio, whose loops it would
poison for good: such a sample enters the front end as 0, and every period whose correlator
vector depends on it (:meth:`AerpawReceiver.affected_periods`; a vector also correlates the
previous one's last ``n - 1`` samples, so one NaN usually costs two periods) reports NaN
``power_db``, ``quality_db``, ``snr_db`` and ``delay_chips``, ``locked=False`` and no CIR,
counted in ``invalid_periods``; the loops coast through the zeros (``cfo_hz`` is their estimate).
"""

from __future__ import annotations

import math
import numbers

import numpy as np
import scipy.fft

from ._kernels_aerpaw import costas_kernel, fll_rrc_decimate_kernel, roll_measure_kernel
from .config import SounderConfig
from .errors import ConfigError, InputError
from .measurement import Measurement
from .rrc import rrc_taps

__all__ = ["AerpawReceiver", "band_edge_prototype", "loop_gains"]

MEAN_LO, MEAN_HI = 2000, 3000  # AERPAW's "noise" window of the rolled vector


def loop_gains(loop_bw: float, damping: float = math.sqrt(2.0) / 2.0) -> tuple[float, float]:
    """(alpha, beta) of GNU Radio's ``control_loop`` for *loop_bw* (critically damped by default)."""
    bw = np.float32(loop_bw)
    d = np.float32(damping)
    denom = np.float32(1.0 + 2.0 * d * bw + bw * bw)
    return float(np.float32(4 * d * bw) / denom), float(np.float32(4 * bw * bw) / denom)


def band_edge_prototype(sps: float, rolloff: float, filter_size: int) -> np.ndarray:
    """``t`` (complex64, window order): the FLL's band-edge filters are ``t`` and ``conj(t)``.

    As GNU Radio's ``fll_band_edge_cc::design_filter``: a baseband filter made of two sincs,
    normalised to unit sum, spun to ``-(1+rolloff)/(2*sps)`` cycles per sample.
    """
    m = int(np.rint(filter_size / sps))
    i = np.arange(filter_size)
    k = (-m + i * 2.0 / sps).astype(np.float32)
    bb = (np.sinc(rolloff * k - 0.5) + np.sinc(rolloff * k + 0.5)).astype(np.float32)
    bb = bb / np.float32(bb.sum(dtype=np.float32))
    half = int((filter_size - 1.0) / 2.0)
    kk = ((-half + i) / (2.0 * sps)).astype(np.float32)
    return (bb * np.exp(-2j * np.pi * (1 + rolloff) * kk)).astype(np.complex64)


SIDELOBE_TAPS = 4  # code-sidelobe model of a non-m-sequence: channel taps at chip lags -4..+4 of the peak


class _SidelobeModel:
    """The code's own sidelobes in AERPAW's window, predicted from the peak region of one period.

    The correlation vector of a clean channel is the code's periodic autocorrelation ``R``
    convolved with the chain's chip-spaced response ``g`` (the pulses at the receiver's fixed
    sampling phase, the channel's taps). An m-sequence has ``R(k) = -1`` at every lag but 0, so
    its window holds ``-amp`` throughout whatever ``g`` is: the receiver's ``pw - amp^2``. Any
    other code (a Gold code: three-valued ``R``, mean square ~N) has sidelobes that depend on
    ``g``, i.e. on the channel delay (up to 2x in power between on-chip and half-chip timing),
    so no fixed factor can remove them: ``g`` at lags ``-L..L`` is solved per period from the
    rolled vector there (``c[2+m] = sum_j R(m-j) g_j``, a Toeplitz system dominated by
    ``R(0) = N``), and the noise power is what is left in the window after ``sum_j R(k-j) g_j``.
    """

    def __init__(self, chips: np.ndarray, taps: int = SIDELOBE_TAPS) -> None:
        c = np.asarray(chips, dtype=np.float64)
        n = c.size
        spec = np.fft.rfft(c)
        r = np.rint(np.fft.irfft(spec * np.conj(spec), n=n))  # integers: exact after rounding
        lags = np.arange(-taps, taps + 1)
        window = np.arange(MEAN_LO, MEAN_HI) - 2  # lags of the window from the peak (rolled index 2)
        toeplitz = r[(lags[:, None] - lags[None, :]) % n]
        self.lags = lags
        self.window = window
        self.solve = np.linalg.inv(toeplitz)
        self.predict = r[(window[:, None] - lags[None, :]) % n] @ self.solve

    def noise_power(self, v: np.ndarray, arg: int) -> float:
        """Mean ``|c - predicted sidelobes|^2`` over the window of vector *v* (peak at index *arg*)."""
        n = v.size
        with np.errstate(over="ignore", invalid="ignore"):
            peak_region = v[(arg + self.lags) % n].astype(np.complex128)
            rest = v[(arg + self.window) % n].astype(np.complex128) - self.predict @ peak_region
            return float(np.mean(rest.real * rest.real + rest.imag * rest.imag))


def is_m_sequence(chips: np.ndarray) -> bool:
    """Whether the +-1 code's periodic autocorrelation is -1 at every lag but 0 (an m-sequence's)."""
    c = np.asarray(chips, dtype=np.float64)
    spec = np.fft.rfft(c)
    r = np.rint(np.fft.irfft(spec * np.conj(spec), n=c.size))
    return bool(np.all(r[1:] == -1))


def _is_real(value) -> bool:
    """A real number (int, float, numpy scalar), not a bool, string or ``None``."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _db20(value: float) -> float:
    """``20*log10(value)``: ``-inf`` at 0, NaN for NaN (``log10`` of NaN is not ``-inf``)."""
    if math.isnan(value):
        return math.nan
    return 20.0 * math.log10(value) if value > 0 else -math.inf


class AerpawReceiver:
    """Streaming replica of AERPAW's GNU Radio sounder receiver.

    Parameters
    ----------
    config : SounderConfig
        Waveform parameters.
    gain_rx_db : float
        Subtracted from the correlation peak to give ``power_db`` (AERPAW's scale).
    return_cir : bool
        Attach each period's rolled correlation vector (complex64) to the measurement.
    fll_filter_size : int
        Band-edge filter length (33 in AERPAW's flowgraph).
    fll_bw : float or None
        FLL loop bandwidth in rad/sample; ``None`` is AERPAW's ``2*pi/sps/100``.
    costas_bw : float
        Costas loop bandwidth (0.5 in AERPAW's flowgraph).
    lock_threshold_db : float
        ``locked`` is ``20*log10|c[1]+c[2]+c[3]| - 10*log10(mean|c[2000:3000]|^2) >=
        lock_threshold_db``: the peak over the *power* of the off-peak window. Noise alone reads
        9-15 dB there (the largest of 4095 draws), a signal reads ``36 dB + Ec/N0``, so 20 dB
        means detection down to Ec/N0 ~ -16 dB with a negligible false-alarm rate. (AERPAW's
        ``quality_db`` divides by a *coherent* mean, whose magnitude can be small by chance, so
        noise alone sometimes reads 55-60 dB: it makes a poor lock flag.) Must be finite.

    Attributes
    ----------
    invalid_periods : int
        Periods reported NaN because their correlator vector depends on a non-finite input sample.

    Raises
    ------
    ConfigError
        A parameter is of the wrong type (a string, ``None`` or a bool where a number is meant)
        or out of range.
    """

    def __init__(self, config: SounderConfig = SounderConfig(), gain_rx_db: float = 30.0,
                 return_cir: bool = False, *, fll_filter_size: int = 33, fll_bw: float | None = None,
                 costas_bw: float = 0.5, lock_threshold_db: float = 20.0) -> None:
        if not isinstance(config, SounderConfig):
            raise ConfigError(f"AerpawReceiver: config must be a SounderConfig, got {type(config).__name__}")
        for name, value in (("gain_rx_db", gain_rx_db), ("lock_threshold_db", lock_threshold_db)):
            if not (_is_real(value) and math.isfinite(value)):
                raise ConfigError(f"AerpawReceiver: {name}={value!r} must be a finite number")
        for name, value in (("fll_bw", fll_bw), ("costas_bw", costas_bw)):
            if value is None and name == "fll_bw":
                continue
            if not (_is_real(value) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"AerpawReceiver: {name}={value!r} must be a finite number >= 0 (rad/sample)")
        if not (isinstance(fll_filter_size, (int, np.integer)) and not isinstance(fll_filter_size, bool)
                and fll_filter_size >= 3):
            raise ConfigError(f"AerpawReceiver: fll_filter_size={fll_filter_size!r} must be an integer >= 3")
        if config.n_chips <= MEAN_HI:
            raise ConfigError(f"AerpawReceiver: AERPAW's quality window c[{MEAN_LO}:{MEAN_HI}] needs more than "
                              f"{MEAN_HI} chips per period, got {config.n_chips} (pn_degree={config.pn_degree})")
        self.config = config
        self.gain_rx_db = float(gain_rx_db)
        self.return_cir = bool(return_cir)
        self.lock_threshold_db = float(lock_threshold_db)
        fll_bw = 2 * math.pi / config.sps / 100 if fll_bw is None else float(fll_bw)
        fll_filter_size = int(fll_filter_size)
        proto = band_edge_prototype(config.sps, config.rolloff, fll_filter_size)
        self._be_p = np.ascontiguousarray(proto.real, dtype=np.float32)
        self._be_q = np.ascontiguousarray(proto.imag, dtype=np.float32)
        taps = rrc_taps(1.0, config.sample_rate_hz, config.chip_rate_hz, config.rolloff, config.ntaps)
        self._rrc = np.ascontiguousarray(taps[::-1], dtype=np.float32)
        self._hist = max(self._rrc.size - 1, self._be_p.size + 1)  # the kernel's minimum
        a, b = loop_gains(fll_bw)
        fmax = 2 * math.pi * (2.0 / config.sps)
        # phase, freq, alpha, beta, max, min, and the NCO phasor exp(j*phase) = (1, 0)
        self._fll = np.array([0.0, 0.0, a, b, fmax, -fmax, 1.0, 0.0], dtype=np.float32)
        a, b = loop_gains(costas_bw)
        self._costas = np.array([0.0, 0.0, a, b, 1.0, -1.0], dtype=np.float32)
        self._tail = np.zeros(self._hist, dtype=np.float32), np.zeros(self._hist, dtype=np.float32)
        self._count = 0
        n = config.n_chips
        self._n = n
        self._nfft = scipy.fft.next_fast_len(2 * n - 1)
        chips = config.chips().astype(np.complex64)
        self._chips_fft = np.conj(scipy.fft.fft(chips, self._nfft))
        # None for an m-sequence (AERPAW's code, Gold code 1): pw - amp^2 is exact there
        self._sidelobes = None if is_m_sequence(config.chips()) else _SidelobeModel(config.chips())
        # The correlator's input: the previous vector's last n-1 samples, then the current one.
        self._corr = np.zeros(2 * n - 1, dtype=np.complex64)
        self._fill = 0  # samples of the current vector in self._corr[n-1:]
        self._period = 0
        self.sample_index = 0  # input samples consumed
        # GNU Radio's FLL has history filter_size + 1: its output is its input delayed by
        # filter_size samples (zeros first), and the last filter_size inputs wait for more.
        self._delay = np.zeros(fll_filter_size, dtype=np.complex64)
        self._fll_delay = fll_filter_size
        self._cfo_hz = 0.0  # the loops' estimate at the last correlator input
        # Periods that depend on a non-finite input sample: merged [first, last] ranges, oldest first.
        self._bad: list[list[int]] = []
        self.invalid_periods = 0

    # ---- stages -------------------------------------------------------------------------
    def _run_front(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """FLL -> RRC -> decimation -> Costas over *x*: (samples, CFO estimate in Hz after each)."""
        n = x.size
        wr = np.empty(self._hist + n, dtype=np.float32)
        wi = np.empty(self._hist + n, dtype=np.float32)
        wr[: self._hist], wi[: self._hist] = self._tail
        out = np.empty(n // self.config.sps + 1, dtype=np.complex64)
        fll_freq = np.empty(out.size, dtype=np.float32)
        n_out, self._count = fll_rrc_decimate_kernel(
            x, wr, wi, self._hist, self._be_p, self._be_q, self._rrc, self._fll, self._count,
            self.config.sps, out, fll_freq)
        self._tail = wr[:self._hist].copy(), wi[:self._hist].copy()
        dec = out[:n_out]
        costas_freq = np.empty(n_out, dtype=np.float32)
        costas_kernel(dec, self._costas, dec, costas_freq)
        cfg = self.config
        cfo = (fll_freq[:n_out] * (-cfg.sample_rate_hz) + costas_freq * cfg.chip_rate_hz) / (2 * math.pi)
        return dec, cfo

    def affected_periods(self, index: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """The periods whose correlator vector depends on input sample *index*.

        Parameters
        ----------
        index : int or numpy.ndarray
            Stream indices of input samples (0 is the first sample ever processed).

        Returns
        -------
        first, last : numpy.ndarray
            int64, shaped like *index*: periods ``first .. last`` (inclusive) depend on it.

        Notes
        -----
        The FLL delays its input by ``fll_filter_size`` (``d``) samples and the RRC (``L`` taps)
        spreads it, so input ``s`` reaches the kept samples ``j`` with ``s + d <= (j+1)*sps - 1
        <= s + d + L - 1``; vector ``k`` correlates kept samples ``k*n - (n-1) .. k*n + n - 1``
        (the previous vector's last ``n - 1``, then its own ``n``). The loops are not counted:
        they see a 0 in place of a non-finite sample, a transient and not a NaN.
        """
        s = np.asarray(index, dtype=np.int64)
        sps, n = self.config.sps, self._n
        d, taps = self._fll_delay, self._rrc.size
        j_lo = -(-(s + d + 1) // sps) - 1
        j_hi = (s + d + taps) // sps - 1
        return j_lo // n, (j_hi + n - 1) // n

    def _mark_invalid(self, first_index: int, bad: np.ndarray) -> None:
        """Record the periods hit by the non-finite samples at ``first_index + nonzero(bad)``."""
        lo, hi = self.affected_periods(first_index + np.flatnonzero(bad))
        # both ends grow with the sample index, so the ranges arrive sorted: merge the touching
        # ones in one pass (a burst of a million NaN is one range, not a Python loop)
        new = np.flatnonzero(lo[1:] > hi[:-1] + 1) + 1
        starts, ends = np.r_[0, new], np.r_[new - 1, lo.size - 1]
        for a, b in zip(lo[starts].tolist(), hi[ends].tolist()):
            if self._bad and a <= self._bad[-1][1] + 1:
                self._bad[-1][1] = max(self._bad[-1][1], b)
            else:
                self._bad.append([a, b])

    def _is_invalid(self, period: int) -> bool:
        while self._bad and self._bad[0][1] < period:
            self._bad.pop(0)
        return bool(self._bad) and self._bad[0][0] <= period

    def _measure(self) -> Measurement:
        """The formulas on the completed correlator vector."""
        n = self._n
        cfg = self.config
        sample_index = self._period * cfg.period_samples
        if self._is_invalid(self._period):
            # the vector saw zeros in place of non-finite input: not a reading of the channel
            self.invalid_periods += 1
            m = Measurement(
                period=self._period, sample_index=sample_index, t_s=sample_index / cfg.sample_rate_hz,
                power_db=math.nan, quality_db=math.nan, snr_db=math.nan, cfo_hz=self._cfo_hz,
                delay_chips=math.nan, locked=False, cir=None)
            self._period += 1
            return m
        spec = scipy.fft.fft(self._corr, self._nfft)
        with np.errstate(over="ignore", invalid="ignore"):  # a period with an overflowed sample reads inf/NaN
            v = scipy.fft.ifft(spec * self._chips_fft)[:n]  # v[t] = sum_m chip[m] * x[t + m]
        arg, peak, mean_abs, pw = roll_measure_kernel(v, MEAN_LO, MEAN_HI)
        peak_db, mean_db = _db20(peak), _db20(mean_abs)
        # SNR per chip after the matched filter (Ec/N0): the correlation of N chips of noise has
        # variance N*sigma^2, and the code's own sidelobes in the window are not noise: -amp each
        # for an m-sequence; for another code (Gold) predicted from the peak region (_SidelobeModel).
        amp = peak / n
        if self._sidelobes is None:
            noise = pw - amp * amp
        else:
            noise = self._sidelobes.noise_power(v, arg)
        if math.isnan(noise):
            snr_db = math.nan  # an overflow in the float32 chain: unknown, not infinite
        elif noise > 0 and amp > 0:
            snr_db = 0.5 * _db20(n * amp * amp / noise)  # the ratio is 0 when noise overflowed to inf
        else:
            snr_db = math.inf
        quality_db = peak_db - mean_db
        if math.isnan(peak) or math.isnan(pw):
            peak_to_noise_db = math.nan  # compares False: not locked
        elif peak > 0:
            peak_to_noise_db = peak_db - 10.0 * math.log10(pw) if pw > 0 else math.inf
        else:
            peak_to_noise_db = -math.inf  # silence is not a lock
        cfo_hz = self._cfo_hz
        cir = None
        if self.return_cir:
            cir = np.roll(v, 2 - arg).astype(np.complex64)
        m = Measurement(
            period=self._period, sample_index=sample_index, t_s=sample_index / cfg.sample_rate_hz,
            power_db=peak_db - self.gain_rx_db, quality_db=quality_db, snr_db=snr_db, cfo_hz=cfo_hz,
            delay_chips=float(arg), locked=bool(peak_to_noise_db >= self.lock_threshold_db), cir=cir)
        self._period += 1
        return m

    # ---- public -------------------------------------------------------------------------
    def process(self, iq: np.ndarray) -> list[Measurement]:
        """Feed the next chunk (any size, complex64); return the periods it completed.

        A non-finite sample enters the loops as 0 and makes the periods that depend on it NaN
        (see the module docstring); the caller's array is not modified.
        """
        iq = np.asarray(iq)
        if iq.ndim != 1:
            raise InputError(f"AerpawReceiver.process: expected a 1-D complex array, got shape {iq.shape}")
        if not np.iscomplexobj(iq):
            raise InputError(f"AerpawReceiver.process: expected complex samples, got {iq.dtype}")
        iq = np.ascontiguousarray(iq, dtype=np.complex64)
        bad = ~np.isfinite(iq)
        if bad.any():
            # pointwise, so chunking cannot change it; NaN in the float32 loop state never leaves
            self._mark_invalid(self.sample_index, bad)
            iq = np.where(bad, np.complex64(0), iq)
        self.sample_index += iq.size
        d = self._delay.size
        if iq.size >= d:
            dec0, cfo0 = self._run_front(self._delay)
            dec1, cfo1 = self._run_front(iq[: iq.size - d])
            dec, cfo = np.concatenate([dec0, dec1]), np.concatenate([cfo0, cfo1])
            self._delay = iq[iq.size - d:].copy()
        else:
            dec, cfo = self._run_front(self._delay[: iq.size])
            self._delay = np.concatenate([self._delay[iq.size:], iq])
        out: list[Measurement] = []
        n = self._n
        pos = 0
        while pos < dec.size:
            take = min(dec.size - pos, n - self._fill)
            self._corr[n - 1 + self._fill: n - 1 + self._fill + take] = dec[pos: pos + take]
            self._fill += take
            pos += take
            self._cfo_hz = float(cfo[pos - 1])
            if self._fill == n:
                out.append(self._measure())
                self._corr[: n - 1] = self._corr[n:]
                self._fill = 0
        return out

    @property
    def cfo_hz(self) -> float:
        """The loops' carrier-offset estimate at the latest decimated sample (Hz)."""
        return self._cfo_hz
