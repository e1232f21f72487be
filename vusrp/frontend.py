"""The virtual RX and TX analogue front ends: what a real radio does to the samples.

RX, in order:

1. **Tuning** (``RxTuning``, per stream, before any resampling): a transmitter at ``f_tx``
   received by a chain tuned to ``f_rx`` appears at ``f_tx - f_rx``. The source's band
   ``|f| < source_rate/2`` is mixed at the source rate, with a phase that follows the absolute
   sample time (its start is reduced modulo one cycle in exact integers, so the result is the
   same whatever the chunking, at UNIX-time tick counts too), and what lands outside the RX band
   ``|f| < rx_rate/2`` is cut: by a complex band-pass (``RxTuning.taps``, run by the stream's
   ``StreamingResampler`` with its delay compensated, so the timestamps stay exact), or by the
   resampler's own low-pass where that already does it. A source band wholly outside the RX band
   gives nothing. Without an offset nothing is added (no filter at equal rates).
   ``RxFrontEnd.process`` mixes too when called with another frequency, without a band limit
   (a bare tone shift, for tests and tools).
2. **Noise floor**: complex white Gaussian noise referred to the input, of power
   ``noise_dbfs`` (dB full scale) at the reference gain; it scales with the gain like the
   signal, as the LNA's noise does. ``noise_dbfs=None`` turns it off.
3. **Gain**: ``10**((gain_db - gain_ref_db)/20)``. At the reference gain (30 dB, the
   AERPAW sounder's ``gain_rx_db``) the samples pass unscaled, so the sounder's power
   scale (``power_db = 20 log10|c| - gain_rx_db``) reads the same at any gain until clipping.
4. **Full-scale clipping** of I and Q at +-1.0. A chain that changes nothing (no noise, the
   reference gain, no offset) keeps a sample at exactly ``SC16_MIN`` (-32768/32767, an sc16
   source's most negative code) instead of clipping it to -32767.
5. **ADC quantisation** to ``adc_bits`` (12, the B205mini's AD9364) for ``sc16`` output,
   in the MSBs of the int16 as UHD delivers them (``sc16_from_fc32``): the code whose fc32
   value, as UHD converts it, is nearest the sample. An sc16 source's
   samples on that grid come back unchanged through a chain that changes nothing.

TX (``TxFrontEnd.process``): the gain relative to its reference, then clipping at full scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from .errors import ConfigError

__all__ = ["RxFrontEnd", "RxTuning", "TxFrontEnd", "fc32_from_sc16", "sc16_from_fc32", "sc16_scale", "SC16_SCALE",
           "SC16_MIN"]

SC16_SCALE = 32767.0
SC16_MIN = np.float32(-32768.0 / SC16_SCALE)  # the int16 minimum in fc32 (UHD's scale): -1.00003
# The band limit after a tuning offset: Kaiser(5.0) (-54 dB stopband, like the resampler's
# default, which has 10) with this many zero crossings per side at the narrower of the two
# rates: a transition about 10 % of that rate wide, centred on the band edge (-6 dB there);
# 33 taps at equal rates.
BAND_ZEROS = 16


def fc32_from_sc16(iq: np.ndarray) -> np.ndarray:
    """int16 (n, 2) -> complex64, full scale 32767 -> 1.0 (UHD's convention)."""
    out = np.empty(iq.shape[0], np.complex64)
    view = out.view(np.float32).reshape(-1, 2)
    np.multiply(iq, np.float32(1.0 / SC16_SCALE), out=view, casting="unsafe")
    return out


def sc16_scale(bits: int) -> float:
    """Codes per unit of full scale of the *bits*-bit quantiser of :func:`sc16_from_fc32`:
    ``32767 / step`` with ``step = 2**(16-bits)``, the inverse of UHD's sc16 -> fc32 scale
    (``fc32_from_sc16``: code ``k`` in the MSBs reads ``k * step / 32767``). So the ADC gives the
    code whose fc32 value is nearest the sample (a uniform quantiser on UHD's output grid), every
    code comes back from the value UHD makes of it, and the top of the range saturates: at 12
    bits 1.0 is 2047.9 codes (2047, the top code) and -1.0 is -2048. At 16 bits it is 32767.
    """
    return SC16_SCALE / (1 << (16 - bits))


def sc16_from_fc32(x: np.ndarray, bits: int = 16) -> np.ndarray:
    """complex64 -> int16 (n, 2), quantised to *bits* in the MSBs and saturated.

    The codes are ``rint(x * sc16_scale(bits))`` within the two's complement range
    ``[-2**(bits-1), 2**(bits-1) - 1]``, shifted into the MSBs. It inverts
    :func:`fc32_from_sc16` on every int16 value whose low ``16 - bits`` bits are zero, the
    most negative one (-32768, -1.00003 in fc32) included, so a recording of such samples
    comes back bit for bit through an identity chain.
    """
    if not 1 < bits <= 16:
        raise ConfigError(f"adc_bits={bits} must be within [2, 16]")
    pairs = np.asarray(x, np.complex64).view(np.float32).reshape(-1, 2)
    top = float(2 ** (bits - 1))
    step = 1 << (16 - bits)
    q = np.rint(np.clip(pairs * np.float32(sc16_scale(bits)), -top, top - 1.0))
    return (q * step).astype(np.int16)


def _gain_factor(gain_db: float, ref_db: float) -> float:
    return 10.0 ** ((gain_db - ref_db) / 20.0)


def _mix(x: np.ndarray, first_tick: int, cycles: tuple[int, int], cycles_per_sample: float) -> np.ndarray:
    """*x* times exp(2j pi f t), complex64, the phase of sample k being frac((first_tick + k) * f / rate).

    *cycles* is ``f / rate`` as an exact ``(num, den)``: the first sample's phase in cycles is
    computed in integers (a float product at UNIX-time ticks, ~3e15, is off by ~0.1 rad and
    steps at every frame edge).
    """
    num, den = cycles
    start = (int(first_tick) * num % den) / den
    phase = (start + cycles_per_sample * np.arange(x.shape[0], dtype=np.float64)) * (2 * np.pi)
    return (x * np.exp(1j * phase)).astype(np.complex64)


@dataclass(frozen=True)
class RxTuning:
    """How a source at *source_rate_hz*, *offset_hz* from the RX's centre, reaches the RX band.

    The source occupies ``|f| < source_rate_hz/2`` of its own baseband; after the offset mix
    that is ``offset_hz +- source_rate_hz/2`` of the RX's, of which the RX keeps
    ``|f| < rx_rate_hz/2``. Build it with :meth:`plan`.

    Attributes
    ----------
    band_hz : tuple of float or None
        The band that reaches the RX, in the RX baseband (Hz, low and high edge); None when
        nothing does.
    band_limit : bool
        A filter must cut the mixed samples to ``band_hz``: the offset is not zero and the
        resampler's own low-pass (when the RX rate is lower) does not already do it.
    """

    source_rate_hz: float
    rx_rate_hz: float
    offset_hz: float
    band_hz: tuple[float, float] | None
    band_limit: bool
    cycles: tuple[int, int] = (0, 1)

    @classmethod
    def plan(cls, source_rate_hz: float, rx_rate_hz: float, offset_hz: float) -> RxTuning:
        """The tuning of a source at *source_rate_hz* and *offset_hz* into an RX at *rx_rate_hz*."""
        lo = max(offset_hz - source_rate_hz / 2, -rx_rate_hz / 2)
        hi = min(offset_hz + source_rate_hz / 2, rx_rate_hz / 2)
        if hi <= lo:
            return cls(source_rate_hz, rx_rate_hz, offset_hz, None, False)
        ratio = Fraction(offset_hz) / Fraction(source_rate_hz)  # exact: floats are dyadic rationals
        # Mixed at the source rate, what leaves +-source_rate/2 wraps round; it lands outside the
        # RX band (and the resampler's low-pass at rx_rate/2 removes it) only when both edges of
        # the band kept are the RX band's own, which needs a source rate above the RX rate.
        edges_are_rx = lo == -rx_rate_hz / 2 and hi == rx_rate_hz / 2
        band_limit = offset_hz != 0.0 and not (edges_are_rx and source_rate_hz > rx_rate_hz)
        return cls(source_rate_hz, rx_rate_hz, offset_hz, (lo, hi), band_limit, (ratio.numerator, ratio.denominator))

    def mix(self, x: np.ndarray, first_tick: int) -> np.ndarray:
        """*x* (complex64, at the source rate, first sample at source tick *first_tick*) mixed to the offset.

        Zeros when nothing reaches the RX band; *x* itself when the offset is zero.
        """
        if self.band_hz is None:
            return np.zeros(x.shape[0], np.complex64)
        if self.offset_hz == 0.0:
            return x
        num, den = self.cycles
        n = x.shape[0]
        if den < 1 << 31 and n < 1 << 31:
            # each sample's phase frac((tick + k) * num / den) from integers: the same value for
            # the same absolute sample whatever the chunking (bit for bit)
            steps = np.arange(n, dtype=np.int64)
            steps *= num % den
            steps += int(first_tick) * num % den
            steps %= den
            cycles = steps / den
        else:  # an offset/rate ratio with a huge denominator (rates not integers): float steps
            cycles = (int(first_tick) * num % den) / den + (self.offset_hz / self.source_rate_hz) * np.arange(
                n, dtype=np.float64)
            cycles -= np.floor(cycles)
        # in [0, 1): float32 resolves 6e-8 cycle there, and its sin/cos cost a tenth of a
        # complex128 exp (this is the offset path's hot loop)
        phase = cycles.astype(np.float32)
        phase *= np.float32(2 * np.pi)
        lo = np.empty(x.shape[0], np.complex64)
        np.cos(phase, out=lo.real)
        np.sin(phase, out=lo.imag)
        lo *= x
        return lo

    def taps(self, up: int, down: int) -> np.ndarray | None:
        """The filter, at ``up * source_rate_hz``, that resamples by *up*/*down* and keeps ``band_hz``.

        None when the resampler's default low-pass is the right filter (no band limit needed).
        Complex (a band-pass centred on the band, ``-6 dB`` at its edges), gain *up*, odd length
        ``2 * BAND_ZEROS * max(up, down) + 1``.
        """
        if not self.band_limit:
            return None
        fs = up * self.source_rate_hz
        half = BAND_ZEROS * max(up, down)
        lo, hi = self.band_hz
        # Imported here: scipy.signal takes 1.2-1.6 s to import, and most processes that import
        # vusrp never resample (sounder/pn.py spares its receivers the same import).
        from scipy import signal

        prototype = signal.firwin(2 * half + 1, (hi - lo) / 2, window=("kaiser", 5.0), fs=fs)
        shift = np.exp(2j * np.pi * ((lo + hi) / 2 / fs) * np.arange(-half, half + 1))
        return prototype * up * shift


@dataclass
class RxFrontEnd:
    """The virtual receive chain (see the module docstring)."""

    rng: np.random.Generator
    rate_hz: float = 1e6
    center_freq_hz: float = 0.0
    gain_db: float = 30.0
    gain_ref_db: float = 30.0
    noise_dbfs: float | None = -100.0
    adc_bits: int = 12
    clip: bool = True
    # (offset_hz, rate_hz) -> offset/rate as (num, den): Fraction is slow, the pair changes rarely
    _mix_key: tuple[float, float] | None = field(default=None, init=False, repr=False, compare=False)
    _mix_ratio: tuple[int, int] = field(default=(0, 1), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not 2 <= self.adc_bits <= 16:
            raise ConfigError(f"adc_bits={self.adc_bits} must be within [2, 16]")

    def _cycles_ratio(self, offset_hz: float) -> tuple[int, int]:
        """``offset_hz / rate_hz`` as an exact ``(num, den)``, recomputed only when either changes."""
        key = (offset_hz, self.rate_hz)
        if key != self._mix_key:
            ratio = Fraction(offset_hz) / Fraction(self.rate_hz)  # exact: floats are dyadic rationals
            self._mix_ratio = (ratio.numerator, ratio.denominator)
            self._mix_key = key
        return self._mix_ratio

    def offset_hz(self, source_freq_hz: float) -> float:
        """Where a source at *source_freq_hz* lands in this chain's baseband."""
        return source_freq_hz - self.center_freq_hz

    def process(self, x: np.ndarray, first_tick: int, source_freq_hz: float,
                rng: np.random.Generator | None = None) -> np.ndarray:
        """Apply the chain to complex64 *x* whose first sample is at tick *first_tick*.

        The noise is drawn from *rng* (default: the chain's own generator). A *source_freq_hz*
        other than the centre mixes *x* to the offset with no band limit (zeros beyond
        ``+-rate/2``); ``RXStreamer`` tunes with ``RxTuning`` first and passes the centre.
        """
        offset = self.offset_hz(source_freq_hz)
        if abs(offset) >= self.rate_hz / 2:
            y = np.zeros(x.shape[0], np.complex64)
        elif offset != 0.0:
            y = _mix(x, first_tick, self._cycles_ratio(offset), offset / self.rate_hz)
        else:
            y = np.array(x, dtype=np.complex64, copy=True)
        if self.noise_dbfs is not None:
            sigma = math.sqrt(10.0 ** (self.noise_dbfs / 10.0) / 2.0)
            noise = (self.rng if rng is None else rng).standard_normal(2 * y.shape[0], dtype=np.float32)
            noise *= np.float32(sigma)
            y.view(np.float32)[:] += noise
        factor = _gain_factor(self.gain_db, self.gain_ref_db)
        if factor != 1.0:
            y *= np.float32(factor)
        if self.clip:
            pairs = y.view(np.float32)
            # an unscaled, noiseless chain passes what an sc16 source's ADC gave: its most negative
            # code, -32768 (exactly SC16_MIN in fc32), is kept; clipping would make it -32767
            keep = None
            if self.noise_dbfs is None and factor == 1.0 and offset == 0.0 and pairs.size and pairs.min() < -1.0:
                keep = pairs == SC16_MIN
            np.clip(pairs, -1.0, 1.0, out=pairs)
            if keep is not None:
                pairs[keep] = SC16_MIN
        return y

    def to_cpu(self, y: np.ndarray, cpu_format: str) -> np.ndarray:
        """complex64 after the chain -> the host format (sc16 is quantised to ``adc_bits``)."""
        if cpu_format == "sc16":
            return sc16_from_fc32(y, self.adc_bits)
        return y


@dataclass
class TxFrontEnd:
    """The virtual transmit chain: gain relative to ``gain_ref_db`` and full-scale clipping."""

    gain_db: float = 0.0
    gain_ref_db: float = 0.0

    def process(self, x: np.ndarray, cpu_format: str) -> np.ndarray:
        """Scaled and clipped samples in the wire format matching *cpu_format* (a new array)."""
        factor = _gain_factor(self.gain_db, self.gain_ref_db)
        if cpu_format == "sc16":
            if factor == 1.0:
                return np.array(x, dtype=np.int16, copy=True).reshape(-1, 2)
            return sc16_from_fc32(fc32_from_sc16(x) * np.float32(factor))
        y = np.array(x, dtype=np.complex64, copy=True).reshape(-1)
        if factor != 1.0:
            y *= np.float32(factor)
        pairs = y.view(np.float32)
        if factor != 1.0 or (pairs.size and np.abs(pairs).max() > 1.0):
            np.clip(pairs, -1.0, 1.0, out=pairs)
        return y
