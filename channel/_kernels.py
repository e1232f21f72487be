"""numba kernels that apply a generated channel realisation to complex64 IQ (no checks here).

The public wrapper is :meth:`channel.link.Link.apply_iq`; plain-numpy references of every
kernel live in ``tests/test_channel_kernels.py``.

Noise is drawn inside the kernel from a counter-based generator (SplitMix64 of
``seed + counter * golden``, one 64-bit draw per complex sample), so a stream processed in
chunks equals the stream processed at once, and the numpy reference reproduces it exactly.
Each Gaussian is the Irwin-Hall sum of four bytes of that draw (bytes 0-3 for I, 4-7 for Q),
scaled to unit variance: 1021 levels, tails ending at 3.46 sigma, which a receiver integrating
thousands of samples cannot tell from Gaussian; one draw instead of two keeps the kernel above
100 MS/s with every effect on.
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
_MASK8 = np.uint64(0xFF)
# sum of four U{0..255} bytes: mean 510, variance 4 * (256^2 - 1) / 12
NORMAL_SCALE = 1.0 / math.sqrt(4.0 * (256.0 ** 2 - 1.0) / 12.0)
_NORMAL_MEAN = 510.0


@njit(**JIT)
def _mix(z):
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(**JIT)
def _bytes_normal(z):
    s = (z & _MASK8) + ((z >> np.uint64(8)) & _MASK8) + ((z >> np.uint64(16)) & _MASK8) + ((z >> np.uint64(24)) & _MASK8)
    return (float(s) - _NORMAL_MEAN) * NORMAL_SCALE


@njit(**JIT)
def splitmix64_normal_pair(seed, counter):
    """Two unit-variance normals for sample ``counter`` of stream ``seed`` (real, imaginary)."""
    z = _mix(seed + (counter + np.uint64(1)) * GOLDEN)
    return _bytes_normal(z), _bytes_normal(z >> np.uint64(32))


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
        Fractional-delay change per sample (the sample-clock offset), ``|dmu| < 1``.
    dphase : float
        Carrier phase step per sample (carrier offset plus Doppler), radians.
    sigma : float64[:]
        Noise standard deviation per real component, one value per grid segment (the noise
        level may move from one sounder period to the next).
    seed, counter0 : uint64
        Noise stream and the index of this block's first sample in it.
    clip : float
        Clipping level per rail (0: off).

    Notes
    -----
    Sample ``i`` is ``((1 - mu_i) x[i] + mu_i x[i-1]) g_i e^{j(phase + i dphase)} + noise``,
    clipped, with ``mu_i = (mu + i dmu) mod 1``. Within a grid segment nothing is carried from
    sample to sample (the phasor comes from a per-call table), so the loop vectorises.
    """
    n = x.size
    mu0 = state[0]
    phase = state[1]
    prev0 = complex(state[2], state[3])
    seg = min(grid_step, max(n, 1))
    rot_re = np.empty(seg)
    rot_im = np.empty(seg)
    for j in range(seg):
        rot_re[j] = math.cos(j * dphase)
        rot_im[j] = math.sin(j * dphase)
    clipped = clip > 0.0
    k = 0
    while k * grid_step < n:
        start = k * grid_step
        stop = min(start + grid_step, n)
        g0r = gain_re[k]
        g0i = gain_im[k]
        dgr = (gain_re[k + 1] - g0r) / grid_step
        dgi = (gain_im[k + 1] - g0i) / grid_step
        p = phase + start * dphase
        p0r = math.cos(p)
        p0i = math.sin(p)
        sig = sigma[k]
        noisy = sig > 0.0
        mu_s = mu0 + start * dmu
        mu_s -= math.floor(mu_s)
        for i in range(start, stop):
            j = i - start
            mu = mu_s + j * dmu
            if mu >= 1.0:
                mu -= 1.0
            elif mu < 0.0:
                mu += 1.0
            if i > 0:
                pr = x[i - 1].real
                pi = x[i - 1].imag
            else:
                pr = prev0.real
                pi = prev0.imag
            xr = (1.0 - mu) * x[i].real + mu * pr
            xi = (1.0 - mu) * x[i].imag + mu * pi
            gr = g0r + j * dgr
            gi = g0i + j * dgi
            # c = g * e^{j p0} * rot[j]
            ar = p0r * rot_re[j] - p0i * rot_im[j]
            ai = p0r * rot_im[j] + p0i * rot_re[j]
            cr = gr * ar - gi * ai
            ci = gr * ai + gi * ar
            re = xr * cr - xi * ci
            im = xr * ci + xi * cr
            if noisy:
                nr, ni = splitmix64_normal_pair(seed, counter0 + np.uint64(i))
                re += sig * nr
                im += sig * ni
            if clipped:
                re = min(max(re, -clip), clip)
                im = min(max(im, -clip), clip)
            out[i] = complex(re, im)
        k += 1
    end_mu = mu0 + n * dmu
    state[0] = end_mu - math.floor(end_mu)
    end = phase + n * dphase
    state[1] = end - 2.0 * math.pi * math.floor(end / (2.0 * math.pi))
    if n > 0:
        state[2] = x[n - 1].real
        state[3] = x[n - 1].imag
