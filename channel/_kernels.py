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

__all__ = ["apply_channel_kernel", "compose_gain_kernel", "splitmix64_normal_pair", "GOLDEN", "NORMAL_SCALE"]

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


@njit(**JIT)
def compose_gain_kernel(amp_db, los_cycles, idx, f_idx, f_cycles, cos_angles, phases, los_amp, diffuse_amp,
                        out_re, out_im):
    """The complex gain grid: ``10^(amp/20) e^{j 2 pi los} h``, ``h`` the Rician fading.

    Parameters
    ----------
    amp_db, los_cycles, idx : float64[:]
        Per fine-grid point: the large-scale gain (dB), the LOS Doppler phase (cycles) and the
        sample index of the point in the block.
    f_idx, f_cycles : float64[:]
        Sample indices (increasing, spanning ``idx``) where the fading is evaluated, and its
        integrated maximum-Doppler cycles there; ``h`` is interpolated linearly in between.
        Empty: no fading (``h = 1``).
    cos_angles, phases : float64[:]
        The diffuse scatterers: ``h(c) = los_amp + diffuse_amp sum_k e^{j(2 pi c cos_k + phi_k)}``.
    out_re, out_im : float64[:]
        Output, the length of ``amp_db``.
    """
    m = f_idx.size
    h_re = np.empty(m)
    h_im = np.empty(m)
    for i in range(m):
        sr = 0.0
        si = 0.0
        c = 2.0 * math.pi * f_cycles[i]
        for k in range(cos_angles.size):
            a = c * cos_angles[k] + phases[k]
            sr += math.cos(a)
            si += math.sin(a)
        h_re[i] = los_amp + diffuse_amp * sr
        h_im[i] = diffuse_amp * si
    j = 0
    for i in range(amp_db.size):
        mag = 10.0 ** (amp_db[i] / 20.0)
        ph = 2.0 * math.pi * (los_cycles[i] - math.floor(los_cycles[i]))
        gr = mag * math.cos(ph)
        gi = mag * math.sin(ph)
        if m > 0:
            while j < m - 2 and f_idx[j + 1] < idx[i]:
                j += 1
            if m == 1:
                fr, fi = h_re[0], h_im[0]
            else:
                w = (idx[i] - f_idx[j]) / (f_idx[j + 1] - f_idx[j])
                w = min(max(w, 0.0), 1.0)
                fr = h_re[j] + w * (h_re[j + 1] - h_re[j])
                fi = h_im[j] + w * (h_im[j + 1] - h_im[j])
            gr, gi = gr * fr - gi * fi, gr * fi + gi * fr
        out_re[i] = gr
        out_im[i] = gi
