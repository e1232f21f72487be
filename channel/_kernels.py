"""numba kernels that apply a generated channel realisation to complex64 IQ (no checks here).

The public wrapper is :meth:`channel.link.Link.apply_iq`; plain-numpy references of every
kernel live in ``tests/test_channel_kernels.py``.

Noise is drawn inside the kernel from a counter-based generator (SplitMix64 of
``seed + counter * golden``), so a stream processed in chunks equals the stream processed at
once, and the numpy reference can reproduce it exactly. Each Gaussian is the Irwin-Hall sum of
the four 16-bit words of one 64-bit draw, scaled to unit variance (tails end at 3.46 sigma,
which a correlating receiver integrating thousands of samples cannot tell from Gaussian).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sounder._jit import JIT

__all__ = ["apply_channel_kernel", "splitmix64_normal_pair", "GOLDEN", "NORMAL_SCALE"]

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_MASK16 = np.uint64(0xFFFF)
# sum of four U{0..65535} words: mean 2 * 65535, variance 4 * (65536^2 - 1) / 12
NORMAL_SCALE = 1.0 / math.sqrt(4.0 * (65536.0 ** 2 - 1.0) / 12.0)
_NORMAL_MEAN = 2.0 * 65535.0


@njit(**JIT)
def _mix(z):
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(**JIT)
def _words_normal(z):
    s = (z & _MASK16) + ((z >> np.uint64(16)) & _MASK16) + ((z >> np.uint64(32)) & _MASK16) + (z >> np.uint64(48))
    return (float(s) - _NORMAL_MEAN) * NORMAL_SCALE


@njit(**JIT)
def splitmix64_normal_pair(seed, counter):
    """Two unit-variance normals for sample ``counter`` of stream ``seed`` (real, imaginary)."""
    base = seed + np.uint64(2) * counter * GOLDEN
    return _words_normal(_mix(base + GOLDEN)), _words_normal(_mix(base + np.uint64(2) * GOLDEN))


@njit(**JIT)
def apply_channel_kernel(x, out, state, gain_re, gain_im, grid_step, dmu, dphase, sigma, seed, counter0, clip):
    """Apply one block of a channel realisation.

    Parameters
    ----------
    x, out : complex64[:]
        Input and output blocks (same length; may not alias).
    state : float64[4]
        ``[mu, phase, prev_re, prev_im]``: fractional delay in [0, 1), carrier phase, and the
        previous block's last input sample; updated in place.
    gain_re, gain_im : float64[:]
        Complex channel gain at samples ``0, grid_step, 2 grid_step, ...`` (at least
        ``ceil(n / grid_step) + 1`` points); linear interpolation between them.
    grid_step : int
    dmu : float
        Fractional-delay change per sample (the sample-clock offset).
    dphase : float
        Carrier phase step per sample (carrier offset plus Doppler), radians.
    sigma : float
        Noise standard deviation per real component.
    seed, counter0 : uint64
        Noise stream and the index of this block's first sample in it.
    clip : float
        Clipping level per rail (0: off).
    """
    n = x.size
    mu = state[0]
    phase = state[1]
    prev = complex(state[2], state[3])
    k = 0
    while k * grid_step < n:
        start = k * grid_step
        stop = min(start + grid_step, n)
        g0 = complex(gain_re[k], gain_im[k])
        dg = (complex(gain_re[k + 1], gain_im[k + 1]) - g0) / grid_step
        ph = complex(math.cos(phase + start * dphase), math.sin(phase + start * dphase))
        rot = complex(math.cos(dphase), math.sin(dphase))
        for i in range(start, stop):
            cur = complex(x[i].real, x[i].imag)
            y = (1.0 - mu) * cur + mu * prev
            prev = cur
            y = y * (g0 + (i - start) * dg) * ph
            ph = ph * rot
            mu += dmu
            if mu >= 1.0:
                mu -= 1.0
            elif mu < 0.0:
                mu += 1.0
            re = y.real
            im = y.imag
            if sigma > 0.0:
                nr, ni = splitmix64_normal_pair(seed, counter0 + np.uint64(i))
                re += sigma * nr
                im += sigma * ni
            if clip > 0.0:
                re = min(max(re, -clip), clip)
                im = min(max(im, -clip), clip)
            out[i] = complex(re, im)
        k += 1
    state[0] = mu
    end = phase + n * dphase
    state[1] = end - 2.0 * math.pi * math.floor(end / (2.0 * math.pi))
    state[2] = prev.real
    state[3] = prev.imag
