"""numba kernels: sc16 (interleaved int16 I/Q) <-> fc32 (complex64). No checks here; see convert.py."""

from __future__ import annotations

import numpy as np
from numba import njit

from ._jit import JIT

__all__ = ["fc32_to_sc16_kernel", "sc16_to_fc32_kernel"]


@njit(**JIT)
def sc16_to_fc32_kernel(iq: np.ndarray, scale: float, out: np.ndarray) -> None:
    """``out[i] = (iq[i, 0] + 1j*iq[i, 1]) * scale`` for an (n, 2) int16 array."""
    s = np.float32(scale)
    for i in range(out.shape[0]):
        out[i] = complex(np.float32(iq[i, 0]) * s, np.float32(iq[i, 1]) * s)


@njit(**JIT)
def fc32_to_sc16_kernel(x: np.ndarray, scale: float, out: np.ndarray) -> int:
    """Round ``x * scale`` to int16 pairs, saturating at +-32767/-32768; returns how many
    components were NaN (written as 0) so the caller can report them."""
    bad = 0
    s = np.float64(scale)
    for i in range(x.shape[0]):
        for part in range(2):
            v = np.float64(x[i].real if part == 0 else x[i].imag) * s
            if v != v:  # NaN
                bad += 1
                out[i, part] = 0
            elif v >= 32767.0:
                out[i, part] = 32767
            elif v <= -32768.0:
                out[i, part] = -32768
            else:
                out[i, part] = np.int16(np.rint(v))
    return bad
