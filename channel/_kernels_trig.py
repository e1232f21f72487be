"""A cosine and sine that LLVM can vectorise (no checks here; used inside the channel's kernels).

``math.cos`` / ``math.sin`` are calls into libm, which stop a loop over the shadowing's Fourier
features or the fading's scatterers from vectorising. ``sincos`` reduces the argument by
``pi / 2`` in four parts (Cody-Waite: the first three have 23 significant bits, so ``q * part``
is exact for ``|q| < 2^30``, arguments up to ``MAX_ARGUMENT``, 1.6e9 rad: about 26 days of the
fading's phase at 10 m/s) and evaluates the Taylor series of sine (to ``x^15``) and cosine (to
``x^16``) on ``|r| <= pi / 4``, where their truncation error is below 5e-17: within a few units
in the last place of libm (``tests/test_channel_kernels_trig.py``). Beyond that range, and for
NaN or inf, it returns NaN (seen, not hidden). It is compiled without fastmath
(``JIT_EXACT``), so the reduction is not reassociated away.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sounder._jit import JIT_EXACT

__all__ = ["MAX_ARGUMENT", "cos", "sincos"]

_TWO_OVER_PI = 2.0 / math.pi
_PIO2_1 = 1.570796251296997       # pi / 2 to 23 bits
_PIO2_2 = 7.549789415861596e-08   # the next 23 bits
_PIO2_3 = 5.390302529957765e-15   # the next 23 bits
_PIO2_4 = 3.2820035428735005e-22  # the rest
MAX_ARGUMENT = 1.6e9  # |x| below this: |q| < 2^30, the reduction is exact to the precision of pi / 2 used

_S = tuple((-1.0) ** k / math.factorial(2 * k + 1) for k in range(1, 8))   # x^3 ... x^15
_C = tuple((-1.0) ** k / math.factorial(2 * k) for k in range(1, 9))       # x^2 ... x^16
_S3, _S5, _S7, _S9, _S11, _S13, _S15 = _S
_C2, _C4, _C6, _C8, _C10, _C12, _C14, _C16 = _C


@njit(**JIT_EXACT)
def sincos(x):
    """``(sin x, cos x)``, branch-free (vectorisable), for ``|x| < MAX_ARGUMENT``."""
    q = math.floor(x * _TWO_OVER_PI + 0.5)
    r = (((x - q * _PIO2_1) - q * _PIO2_2) - q * _PIO2_3) - q * _PIO2_4
    z = r * r
    s = r + r * z * (_S3 + z * (_S5 + z * (_S7 + z * (_S9 + z * (_S11 + z * (_S13 + z * _S15))))))
    c = 1.0 + z * (_C2 + z * (_C4 + z * (_C6 + z * (_C8 + z * (_C10 + z * (_C12 + z * (_C14 + z * _C16)))))))
    quadrant = np.int64(q)
    swap = (quadrant & 1) != 0
    sin_x = c if swap else s
    cos_x = s if swap else c
    sin_x = -sin_x if (quadrant & 2) != 0 else sin_x
    cos_x = -cos_x if ((quadrant + 1) & 2) != 0 else cos_x
    inside = abs(x) <= MAX_ARGUMENT  # False for NaN too
    return (sin_x if inside else math.nan), (cos_x if inside else math.nan)


@njit(**JIT_EXACT)
def cos(x):
    """``cos x`` by :func:`sincos`."""
    return sincos(x)[1]
