"""numba kernels of the faithful (``aerpaw``) receiver: GNU Radio's blocks, sample for sample.

No checks here; ``rx_aerpaw.py`` validates and keeps the state. Everything is float32, as in
GNU Radio, so the loops see the same rounding regime as the reference chain.

``fll_rrc_decimate_kernel`` fuses three GNU Radio blocks:

* ``fll_band_edge_cc``: per sample, derotate by ``exp(j*phase)``, run the two band-edge filters
  over the last ``filter_size`` derotated samples, ``error = |lower|^2 - |upper|^2``, then the
  second-order ``control_loop`` update (``freq += beta*e; phase += freq + alpha*e``), phase wrap
  to +-2pi and frequency limit. The band-edge taps are ``t`` and ``conj(t)`` (real prototype), so
  with ``A = p.a, B = q.b, C = q.a, D = p.b`` (``t = p + jq``, window ``a + jb``) the error is
  ``4*(A*B - C*D)``: four real dot products per sample.
* ``fir_filter_ccf`` with the RX RRC, evaluated only where ``keep_one_in_n`` keeps a sample.
* ``keep_one_in_n(n)``, which keeps the *last* sample of every ``n`` (indices ``n-1, 2n-1, ...``).

``costas_kernel`` is ``costas_loop_cc`` of order 2 (``error = re*im`` clipped to +-1).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._jit import JIT

__all__ = ["costas_kernel", "fll_rrc_decimate_kernel", "roll_measure_kernel", "sincos_kernel"]

_TWO_PI = np.float32(2.0 * math.pi)
_HALF_PI = math.pi / 2.0
_TWO_OVER_PI = 2.0 / math.pi


@njit(**JIT, inline="always")
def sincos_kernel(phase):
    """``(sin, cos)`` of *phase* to float32 accuracy (|error| < 2e-7 for |phase| <= 4*pi).

    The NCO's ``gr_expj`` is GNU Radio's float ``sincosf``; libm's double sin and cos cost
    more than the rest of the FLL together, so this is the classic reduction to
    ``[-pi/4, pi/4]`` by quadrant and the single-precision minimax polynomials.
    """
    j = math.floor(phase * _TWO_OVER_PI + 0.5)
    r = phase - j * _HALF_PI
    z = r * r
    sn = r + r * z * (-1.6666654611e-1 + z * (8.3321608736e-3 + z * -1.9515295891e-4))
    cs = 1.0 - 0.5 * z + z * z * (4.166664568298827e-2 + z * (-1.388731625493765e-3 + z * 2.443315711809948e-5))
    q = int(j) & 3
    if q == 0:
        return sn, cs
    if q == 1:
        return cs, -sn
    if q == 2:
        return -sn, -cs
    return -cs, sn


@njit(**JIT)
def fll_rrc_decimate_kernel(x, wr, wi, hist, be_p, be_q, rrc, loop, count, decim, out, out_freq):
    """Run FLL -> RRC -> keep-one-in-``decim`` over chunk *x* (complex64).

    Parameters
    ----------
    x : complex64[n]
        Input chunk.
    wr, wi : float32[hist + n]
        Work buffers for the derotated samples; the first *hist* entries hold the previous
        chunk's last *hist* derotated samples on entry and are updated for the next chunk on exit.
    hist : int
        History length, ``max(len(rrc), len(be_p)) - 1``.
    be_p, be_q : float32[filter_size]
        Real and imaginary parts of the band-edge prototype ``t`` in window order (oldest first).
    rrc : float32[ntaps]
        RRC taps reversed (window order, oldest first).
    loop : float32[6]
        ``phase, freq, alpha, beta, max_freq, min_freq`` (phase and freq updated in place).
    count : int
        Samples since the last kept one (0..decim-1) on entry.
    decim : int
        Decimation factor.
    out : complex64[>= n // decim + 1]
        Kept samples.
    out_freq : float32[like out]
        The loop frequency (rad/sample) after each kept sample.

    Returns
    -------
    (n_out, count) : the number of samples written to *out* and the updated counter.
    """
    n = x.shape[0]
    nb = be_p.shape[0]
    nr = rrc.shape[0]
    phase = loop[0]
    freq = loop[1]
    alpha = loop[2]
    beta = loop[3]
    fmax = loop[4]
    fmin = loop[5]
    n_out = 0
    last = nb - 1
    for i in range(n):
        p = hist + i
        # The band-edge dot products over the older samples do not depend on this sample's
        # phase, so they are summed first and only the newest tap waits for the NCO.
        a_ = np.float32(0.0)
        b_ = np.float32(0.0)
        c_ = np.float32(0.0)
        d_ = np.float32(0.0)
        base = p - last
        for k in range(last):
            ar = wr[base + k]
            ai = wi[base + k]
            a_ += be_p[k] * ar
            b_ += be_q[k] * ai
            c_ += be_q[k] * ar
            d_ += be_p[k] * ai
        sn, cs = sincos_kernel(np.float64(phase))
        c = np.float32(cs)
        s = np.float32(sn)
        xr = x[i].real
        xi = x[i].imag
        ar = xr * c - xi * s
        ai = xr * s + xi * c
        wr[p] = ar
        wi[p] = ai
        a_ += be_p[last] * ar
        b_ += be_q[last] * ai
        c_ += be_q[last] * ar
        d_ += be_p[last] * ai
        err = np.float32(4.0) * (a_ * b_ - c_ * d_)
        freq = freq + beta * err
        phase = phase + freq + alpha * err
        while phase > _TWO_PI:
            phase -= _TWO_PI
        while phase < -_TWO_PI:
            phase += _TWO_PI
        if freq > fmax:
            freq = fmax
        elif freq < fmin:
            freq = fmin
        count += 1
        if count == decim:
            count = 0
            yr = np.float32(0.0)
            yi = np.float32(0.0)
            base = p - nr + 1
            for k in range(nr):
                yr += rrc[k] * wr[base + k]
                yi += rrc[k] * wi[base + k]
            out[n_out] = complex(yr, yi)
            out_freq[n_out] = freq
            n_out += 1
    # keep the last `hist` derotated samples for the next chunk
    for k in range(hist):
        wr[k] = wr[n + k]
        wi[k] = wi[n + k]
    loop[0] = phase
    loop[1] = freq
    return n_out, count


@njit(**JIT)
def costas_kernel(x, loop, out, out_freq):
    """GNU Radio's ``costas_loop_cc`` of order 2 over *x*; ``loop = phase, freq, alpha, beta, max, min``.

    *out* may be *x* itself; ``out_freq[i]`` is the loop frequency after sample ``i``.
    """
    phase = loop[0]
    freq = loop[1]
    alpha = loop[2]
    beta = loop[3]
    fmax = loop[4]
    fmin = loop[5]
    one = np.float32(1.0)
    half = np.float32(0.5)
    for i in range(x.shape[0]):
        c = np.float32(math.cos(phase))
        s = -np.float32(math.sin(phase))
        xr = x[i].real
        xi = x[i].imag
        orr = xr * c - xi * s
        oi = xr * s + xi * c
        out[i] = complex(orr, oi)
        err = orr * oi
        err = half * (abs(err + one) - abs(err - one))  # gr::branchless_clip(err, 1)
        freq = freq + beta * err
        phase = phase + freq + alpha * err
        while phase > _TWO_PI:
            phase -= _TWO_PI
        while phase < -_TWO_PI:
            phase += _TWO_PI
        if freq > fmax:
            freq = fmax
        elif freq < fmin:
            freq = fmin
        out_freq[i] = freq
    loop[0] = phase
    loop[1] = freq


@njit(**JIT)
def roll_measure_kernel(v, mean_lo, mean_hi):
    """AERPAW's per-period formulas on one correlation vector *v* (complex).

    Rolls *v* so its peak magnitude sits at index 2 (first maximum, as ``numpy.argmax``) and
    returns ``(peak_index, |c[1]+c[2]+c[3]|, |mean(c[mean_lo:mean_hi])|, mean(|c[mean_lo:mean_hi]|^2))``,
    the last a noise-power estimate over the same off-peak window.
    """
    n = v.shape[0]
    best = -1.0
    arg = 0
    for i in range(n):
        m = v[i].real * v[i].real + v[i].imag * v[i].imag
        if m > best:
            best = m
            arg = i
    shift = 2 - arg  # rolled[j] = v[(j - shift) % n]
    s = v[(1 - shift) % n] + v[(2 - shift) % n] + v[(3 - shift) % n]
    acc = 0.0 + 0.0j
    pw = 0.0
    for j in range(mean_lo, mean_hi):
        z = v[(j - shift) % n]
        acc += z
        pw += z.real * z.real + z.imag * z.imag
    cnt = mean_hi - mean_lo
    return arg, abs(s), abs(acc / cnt), pw / cnt
