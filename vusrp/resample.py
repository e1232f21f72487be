"""A streaming rational resampler (polyphase FIR) whose chunked output equals one-shot.

Used when a frame's sample rate differs from the RX rate. The filter is the same Kaiser
design as ``scipy.signal.resample_poly``; the output is aligned so that output sample
``m`` is the input signal at time ``m / rate_out`` (the filter delay is compensated by
indexing, not by dropping samples), which keeps timestamps exact.
"""

from __future__ import annotations

from fractions import Fraction
from math import gcd

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import signal

from .errors import ConfigError

__all__ = ["StreamingResampler", "rate_ratio"]

_BLOCK = 1 << 15  # outputs per vectorised block (bounds the gather's memory)


def rate_ratio(rate_in_hz: float, rate_out_hz: float, max_den: int = 1000) -> tuple[int, int]:
    """(up, down) with up/down == rate_out/rate_in, denominators limited to *max_den*."""
    if not (rate_in_hz > 0 and rate_out_hz > 0):
        raise ConfigError(f"rates must be > 0, got {rate_in_hz} -> {rate_out_hz}")
    frac = Fraction(rate_out_hz / rate_in_hz).limit_denominator(max_den)
    if frac.numerator > 1000:
        raise ConfigError(f"rate ratio {rate_out_hz}/{rate_in_hz} needs up={frac.numerator} > 1000")
    return frac.numerator, frac.denominator


class StreamingResampler:
    """Resample complex64 by *up*/*down*, in chunks of any size, state kept across chunks.

    Parameters
    ----------
    up, down : int
        Interpolation and decimation factors (reduced by their gcd).
    taps : ndarray, optional
        FIR taps at the upsampled rate, odd length (default: Kaiser(5.0), 10 zero crossings
        per side, gain *up*, like ``resample_poly``).
    """

    def __init__(self, up: int, down: int, taps: np.ndarray | None = None) -> None:
        if up < 1 or down < 1:
            raise ConfigError(f"up={up} and down={down} must be >= 1")
        g = gcd(up, down)
        self.up, self.down = up // g, down // g
        if taps is None and self.up == self.down == 1:
            taps = np.ones(1)
        elif taps is None:
            half = 10 * max(self.up, self.down)
            taps = signal.firwin(2 * half + 1, 1.0 / max(self.up, self.down), window=("kaiser", 5.0)) * self.up
        taps = np.asarray(taps, dtype=np.float64)
        if taps.ndim != 1 or taps.size % 2 == 0:
            raise ConfigError("taps must be a 1-D array of odd length")
        self.taps = taps
        self.delay = (taps.size - 1) // 2  # at the upsampled rate
        phases = -(-taps.size // self.up)
        padded = np.zeros(phases * self.up)
        padded[: taps.size] = taps
        # reversed polyphase matrix: row p holds h[p + q*up] for q = Q-1 ... 0
        self._poly = padded.reshape(phases, self.up).T[:, ::-1].astype(np.float32).copy()
        self._phases = phases
        self._history = np.zeros(phases - 1, np.complex64)
        self._consumed = 0  # absolute index of the next input sample
        self._next_out = 0  # absolute index of the next output sample

    def process(self, x: np.ndarray) -> np.ndarray:
        """Feed *x* (complex64); return every output sample now computable."""
        x = np.asarray(x, dtype=np.complex64)
        if x.size == 0:
            return np.zeros(0, np.complex64)
        buf = np.concatenate([self._history, x])
        last = self._consumed + x.size - 1  # last input index available
        # output m needs input index floor((m*down + delay)/up) <= last
        end = max(self._next_out, -(-((last + 1) * self.up - self.delay) // self.down))
        outs = np.arange(self._next_out, end, dtype=np.int64)
        y = np.empty(outs.size, np.complex64)
        windows = sliding_window_view(buf, self._phases)
        base = self._consumed - (self._phases - 1)  # absolute index of buf[0]
        for lo in range(0, outs.size, _BLOCK):
            n = outs[lo:lo + _BLOCK] * self.down + self.delay
            rows = windows[n // self.up - (self._phases - 1) - base]
            y[lo:lo + _BLOCK] = np.einsum("mq,mq->m", rows, self._poly[n % self.up])
        self._next_out = end
        self._consumed += x.size
        keep = self._phases - 1
        self._history = buf[buf.size - keep:].copy() if keep else np.zeros(0, np.complex64)
        return y
