"""Root-raised-cosine taps, equal to GNU Radio's ``firdes.root_raised_cosine``."""

from __future__ import annotations

import math

import numpy as np

from .errors import ConfigError

__all__ = ["rrc_taps"]


def rrc_taps(gain: float, sample_rate_hz: float, symbol_rate_hz: float, alpha: float, ntaps: int) -> np.ndarray:
    """Root-raised-cosine FIR taps (float64), as GNU Radio's ``firdes.root_raised_cosine``.

    Same formula, same special cases (the centre tap and the ``|4*alpha*t| = 1`` points), same
    odd-length rounding (``ntaps | 1``) and the same normalisation: the taps sum to *gain*.
    GNU Radio returns float32; these are the float64 values it rounds.
    """
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0 and math.isfinite(symbol_rate_hz)
            and symbol_rate_hz > 0):
        raise ConfigError(f"rrc_taps: sample_rate_hz={sample_rate_hz!r} and symbol_rate_hz={symbol_rate_hz!r} "
                          "must be positive")
    if not 0.0 < alpha <= 1.0:
        raise ConfigError(f"rrc_taps: alpha={alpha!r} must be in (0, 1]")
    if isinstance(ntaps, bool) or not isinstance(ntaps, (int, np.integer)) or ntaps < 1:
        raise ConfigError(f"rrc_taps: ntaps={ntaps!r} must be a positive integer")
    ntaps = int(ntaps) | 1
    spb = sample_rate_hz / symbol_rate_hz
    t = np.arange(ntaps, dtype=np.float64) - ntaps // 2
    x1 = np.pi * t / spb
    x2 = 4.0 * alpha * t / spb
    x3 = x2 * x2 - 1.0
    taps = np.empty(ntaps, dtype=np.float64)
    regular = np.abs(x3) >= 1e-6
    centre = t == 0
    with np.errstate(divide="ignore", invalid="ignore"):
        num = np.where(
            centre,
            np.cos((1 + alpha) * x1) + (1 - alpha) * np.pi / (4 * alpha),
            np.cos((1 + alpha) * x1) + np.sin((1 - alpha) * x1) / (4 * alpha * t / spb),
        )
        den = x3 * np.pi
        taps[regular] = (4 * alpha * num / den)[regular]
        # |4*alpha*t/spb| == 1: the limit, as GNU Radio evaluates it
        edge = ~regular
        if np.any(edge):
            if alpha == 1.0:
                taps[edge] = -1.0
            else:
                te = t[edge]
                xe = x1[edge]
                a3 = (1 - alpha) * xe
                a2 = (1 + alpha) * xe
                num_e = (np.sin(a2) * (1 + alpha) * np.pi
                         - np.cos(a3) * ((1 - alpha) * np.pi * spb) / (4 * alpha * te)
                         + np.sin(a3) * spb * spb / (4 * alpha * te * te))
                den_e = -32 * np.pi * alpha**2 * te / spb
                taps[edge] = 4 * alpha * num_e / den_e
    return taps * (gain / taps.sum())
