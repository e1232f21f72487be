"""The virtual RX and TX analogue front ends: what a real radio does to the samples.

RX, in order (``RxFrontEnd.process``):

1. **Tuning**: a transmitter at ``f_tx`` received by a chain tuned to ``f_rx`` appears at
   ``f_tx - f_rx``; the mixing phase follows the absolute sample time, so it is the same
   whatever the chunking (its start is reduced modulo one cycle in exact integers, so this
   holds at UNIX-time tick counts too). Beyond the Nyquist band (``|offset| >= rate/2``)
   nothing of the signal remains.
2. **Noise floor**: complex white Gaussian noise referred to the input, of power
   ``noise_dbfs`` (dB full scale) at the reference gain; it scales with the gain like the
   signal, as the LNA's noise does. ``noise_dbfs=None`` turns it off.
3. **Gain**: ``10**((gain_db - gain_ref_db)/20)``. At the reference gain (30 dB, the
   AERPAW sounder's ``gain_rx_db``) the samples pass unscaled, so the sounder's power
   scale (``power_db = 20 log10|c| - gain_rx_db``) reads the same at any gain until clipping.
4. **Full-scale clipping** of I and Q at +-1.0.
5. **ADC quantisation** to ``adc_bits`` (12, the B205mini's AD9364) for ``sc16`` output,
   in the MSBs of the int16 as UHD delivers them.

TX (``TxFrontEnd.process``): the gain relative to its reference, then clipping at full scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from .errors import ConfigError

__all__ = ["RxFrontEnd", "TxFrontEnd", "fc32_from_sc16", "sc16_from_fc32", "SC16_SCALE"]

SC16_SCALE = 32767.0


def fc32_from_sc16(iq: np.ndarray) -> np.ndarray:
    """int16 (n, 2) -> complex64, full scale 32767 -> 1.0 (UHD's convention)."""
    out = np.empty(iq.shape[0], np.complex64)
    view = out.view(np.float32).reshape(-1, 2)
    np.multiply(iq, np.float32(1.0 / SC16_SCALE), out=view, casting="unsafe")
    return out


def sc16_from_fc32(x: np.ndarray, bits: int = 16) -> np.ndarray:
    """complex64 -> int16 (n, 2), clipped, quantised to *bits* in the MSBs."""
    if not 1 < bits <= 16:
        raise ConfigError(f"adc_bits={bits} must be within [2, 16]")
    pairs = np.asarray(x, np.complex64).view(np.float32).reshape(-1, 2)
    levels = float(2 ** (bits - 1) - 1)
    step = 1 << (16 - bits)
    q = np.rint(np.clip(pairs, -1.0, 1.0) * np.float32(levels))
    return (q * step).astype(np.int16)


def _gain_factor(gain_db: float, ref_db: float) -> float:
    return 10.0 ** ((gain_db - ref_db) / 20.0)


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

        The noise is drawn from *rng* (default: the chain's own generator).
        """
        offset = self.offset_hz(source_freq_hz)
        if abs(offset) >= self.rate_hz / 2:
            y = np.zeros(x.shape[0], np.complex64)
        elif offset != 0.0:
            cycles_per_sample = offset / self.rate_hz
            # the first sample's phase in cycles, frac(first_tick * num / den) in integers: a float
            # product at UNIX-time ticks (~3e15) is off by ~0.1 rad and steps at every frame edge
            num, den = self._cycles_ratio(offset)
            start = (int(first_tick) * num % den) / den
            phase = (start + cycles_per_sample * np.arange(x.shape[0], dtype=np.float64)) * (2 * np.pi)
            y = (x * np.exp(1j * phase)).astype(np.complex64)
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
            np.clip(pairs, -1.0, 1.0, out=pairs)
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
