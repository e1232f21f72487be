"""A streaming rational resampler (polyphase FIR) whose chunked output equals one-shot.

Used when a frame's sample rate differs from the RX rate, and (with complex taps, ``up ==
down == 1`` included) as the RX's band limit after a tuning offset (see ``frontend.RxTuning``).
The default filter is the same Kaiser design as ``scipy.signal.resample_poly``; the output is
aligned so that output sample ``m`` is the input signal at time ``m / rate_out`` (the filter
delay is compensated by indexing, not by dropping samples), which keeps timestamps exact.
Each output is one dot product over its own input window, so it does not depend on how the
input was chunked (bit for bit).

Factors up to ``MAX_FACTOR`` (16384) are allowed: 61.44 MS/s <-> 1 MS/s is exactly 1536/25,
a 30,721-tap default filter (21 taps per output phase when interpolating by 1536; 1229 per
output when decimating by 1536).
"""

from __future__ import annotations

from fractions import Fraction
from math import gcd

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .errors import ConfigError

__all__ = ["StreamingResampler", "rate_ratio", "MAX_FACTOR"]

_BLOCK = 1 << 15  # outputs per vectorised block
_GATHER = 1 << 21  # window elements gathered per block (16 MiB of complex64), whatever the filter length
MAX_FACTOR = 1 << 14  # largest up or down: the default filter then has 327,681 taps (2.6 MB)


def rate_ratio(rate_in_hz: float, rate_out_hz: float, max_factor: int = MAX_FACTOR) -> tuple[int, int]:
    """(up, down) with up/down == rate_out/rate_in, each at most *max_factor*.

    The ratio of the two rates is taken exactly when its terms fit (61.44e6 -> 1e6 is 25/1536),
    else as the closest fraction whose terms do (``Fraction.limit_denominator``).

    Raises
    ------
    ConfigError
        A rate that is not > 0, or a ratio that needs a factor beyond *max_factor*.
    """
    if not (rate_in_hz > 0 and rate_out_hz > 0):
        raise ConfigError(f"rates must be > 0, got {rate_in_hz} -> {rate_out_hz}")
    exact = Fraction(rate_out_hz) / Fraction(rate_in_hz)  # floats are exact dyadic rationals
    frac = exact if max(exact.numerator, exact.denominator) <= max_factor else exact.limit_denominator(max_factor)
    if frac.numerator == 0 or frac.numerator > max_factor:
        raise ConfigError(f"cannot resample {rate_in_hz:g} -> {rate_out_hz:g} Hz: the ratio needs an interpolation "
                          f"or decimation factor above {max_factor}")
    return frac.numerator, frac.denominator


class StreamingResampler:
    """Resample complex64 by *up*/*down*, in chunks of any size, state kept across chunks.

    Parameters
    ----------
    up, down : int
        Interpolation and decimation factors (reduced by their gcd).
    taps : ndarray, optional
        FIR taps at the upsampled rate, odd length, real or complex (a complex band-pass);
        default: Kaiser(5.0), 10 zero crossings per side, gain *up*, like ``resample_poly``.
    """

    def __init__(self, up: int, down: int, taps: np.ndarray | None = None) -> None:
        if up < 1 or down < 1:
            raise ConfigError(f"up={up} and down={down} must be >= 1")
        g = gcd(up, down)
        self.up, self.down = up // g, down // g
        if taps is None and self.up == self.down == 1:
            taps = np.ones(1)
        elif taps is None:
            from scipy import signal  # here, not at the top: its import costs 1.2-1.6 s (frontend.py)

            half = 10 * max(self.up, self.down)
            taps = signal.firwin(2 * half + 1, 1.0 / max(self.up, self.down), window=("kaiser", 5.0)) * self.up
        taps = np.asarray(taps)
        taps = taps.astype(np.complex128 if np.iscomplexobj(taps) else np.float64)
        if taps.ndim != 1 or taps.size % 2 == 0:
            raise ConfigError("taps must be a 1-D array of odd length")
        self.taps = taps
        self.delay = (taps.size - 1) // 2  # at the upsampled rate
        phases = -(-taps.size // self.up)
        padded = np.zeros(phases * self.up, taps.dtype)
        padded[: taps.size] = taps
        # reversed polyphase matrix: row p holds h[p + q*up] for q = Q-1 ... 0 (complex64 for
        # complex taps, float32 for real ones: half the work on the usual path)
        poly_type = np.complex64 if np.iscomplexobj(taps) else np.float32
        self._poly = padded.reshape(phases, self.up).T[:, ::-1].astype(poly_type).copy()
        self._phases = phases
        self._history = np.zeros(phases - 1, np.complex64)
        self._consumed = 0  # absolute index of the next input sample
        self._next_out = 0  # absolute index of the next output sample
        # up == down == 1 (a band limit alone): a plain FIR over [history, x], each output one
        # dot product over its own window as in the general path (2.5x faster than the gather
        # for 33 complex taps; lfilter's zi splits the sums at the chunk edges, not bit-exact)
        self._fir = taps.astype(np.complex64 if np.iscomplexobj(taps) else np.float32) \
            if self.up == self.down == 1 else None

    def _process_fir(self, x: np.ndarray) -> np.ndarray:
        """The up == down == 1 case: output ``n - delay`` from the inputs up to ``n``."""
        buf = np.concatenate([self._history, x])
        y = np.convolve(buf, self._fir, "valid").astype(np.complex64, copy=False)  # y[i]: input index consumed + i
        first = self._consumed - self.delay  # output index of y[0]
        self._consumed += x.size
        keep = self._fir.size - 1
        self._history = buf[buf.size - keep:].copy() if keep else np.zeros(0, np.complex64)
        drop = max(0, self._next_out - first)
        y = y[drop:]
        self._next_out = first + drop + y.size
        return y

    def process(self, x: np.ndarray) -> np.ndarray:
        """Feed *x* (complex64); return every output sample now computable."""
        x = np.asarray(x, dtype=np.complex64)
        if x.size == 0:
            return np.zeros(0, np.complex64)
        if self._fir is not None:
            return self._process_fir(x)
        buf = np.concatenate([self._history, x])
        last = self._consumed + x.size - 1  # last input index available
        # output m needs input index floor((m*down + delay)/up) <= last
        end = max(self._next_out, -(-((last + 1) * self.up - self.delay) // self.down))
        outs = np.arange(self._next_out, end, dtype=np.int64)
        y = np.empty(outs.size, np.complex64)
        windows = sliding_window_view(buf, self._phases)
        base = self._consumed - (self._phases - 1)  # absolute index of buf[0]
        block = max(1, min(_BLOCK, _GATHER // self._phases))  # a 1229-tap window: 1706 outputs a block
        for lo in range(0, outs.size, block):
            n = outs[lo:lo + block] * self.down + self.delay
            rows = windows[n // self.up - (self._phases - 1) - base]
            y[lo:lo + block] = np.einsum("mq,mq->m", rows, self._poly[n % self.up])
        self._next_out = end
        self._consumed += x.size
        keep = self._phases - 1
        self._history = buf[buf.size - keep:].copy() if keep else np.zeros(0, np.complex64)
        return y
