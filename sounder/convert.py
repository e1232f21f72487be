"""Sample-format conversion between sc16 (UHD's interleaved int16 I/Q) and fc32 (complex64).

Full scale is 32767 both ways, so ``fc32 = sc16 / 32767`` and ``1.0`` maps to ``32767``;
values beyond full scale saturate (as a real DAC would) and NaN is an input error.
"""

from __future__ import annotations

import numpy as np

from ._kernels_convert import fc32_to_sc16_kernel, sc16_to_fc32_kernel
from .errors import InputError

__all__ = ["FULL_SCALE", "fc32_to_sc16", "sc16_to_fc32"]

FULL_SCALE = 32767.0


def sc16_to_fc32(iq: np.ndarray, full_scale: float = FULL_SCALE) -> np.ndarray:
    """Convert int16 I/Q, shape ``(n, 2)`` (or flat interleaved, length ``2n``), to complex64."""
    iq = np.asarray(iq)
    if iq.dtype != np.int16:
        raise InputError(f"sc16_to_fc32: expected int16 samples, got {iq.dtype}")
    if iq.ndim == 1:
        if iq.size % 2:
            raise InputError(f"sc16_to_fc32: interleaved I/Q needs an even length, got {iq.size}")
        iq = iq.reshape(-1, 2)
    if iq.ndim != 2 or iq.shape[1] != 2:
        raise InputError(f"sc16_to_fc32: expected shape (n, 2), got {iq.shape}")
    out = np.empty(iq.shape[0], dtype=np.complex64)
    sc16_to_fc32_kernel(np.ascontiguousarray(iq), 1.0 / full_scale, out)
    return out


def fc32_to_sc16(x: np.ndarray, full_scale: float = FULL_SCALE) -> np.ndarray:
    """Convert complex64 samples to int16 I/Q of shape ``(n, 2)``, rounding and saturating.

    complex128 is converted to complex64 first (``IqWriter.write`` hands it complex128 arrays);
    any other dtype (real floats, int16 pairs, complex256) raises ``InputError``: a real array
    is not I/Q, and a silent cast would hide the caller's mistake.
    """
    x = np.asarray(x)
    if x.dtype.kind != "c" or x.dtype.itemsize > 16:  # complex64 or complex128, either byte order
        raise InputError(f"fc32_to_sc16: expected complex64 samples (or complex128), got {x.dtype}")
    x = np.ascontiguousarray(x, dtype=np.complex64)
    if x.ndim != 1:
        raise InputError(f"fc32_to_sc16: expected a 1-D complex array, got shape {x.shape}")
    out = np.empty((x.shape[0], 2), dtype=np.int16)
    bad = fc32_to_sc16_kernel(x, float(full_scale), out)
    if bad:
        raise InputError(f"fc32_to_sc16: {bad} NaN sample component(s) in the input")
    return out
