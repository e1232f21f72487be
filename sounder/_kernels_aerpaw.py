"""numba kernels of the faithful (``aerpaw``) receiver: GNU Radio's blocks, sample for sample.

No checks here; ``rx_aerpaw.py`` validates and keeps the state. Everything is float32, as in
GNU Radio, so the loops see the same rounding regime as the reference chain.

``fll_rrc_decimate_kernel`` fuses three GNU Radio blocks:

* ``fll_band_edge_cc``: per sample, derotate by ``exp(j*phase)``, run the two band-edge filters
  over the last ``filter_size`` derotated samples, ``error = |lower|^2 - |upper|^2``, then the
  second-order ``control_loop`` update (``freq += beta*e; phase += freq + alpha*e``), phase wrap
  to +-2pi and frequency limit. The band-edge taps are ``t`` and ``conj(t)`` (real prototype), so
  with ``A = p.a, B = q.b, C = q.a, D = p.b`` (``t = p + jq``, window ``a + jb``) the error is
  ``4*(A*B - C*D)``: four real dot products per sample (the kernel's notes say how the serial
  dependency chain is kept short).
* ``fir_filter_ccf`` with the RX RRC, evaluated only where ``keep_one_in_n`` keeps a sample.
* ``keep_one_in_n(n)``, which keeps the *last* sample of every ``n`` (indices ``n-1, 2n-1, ...``).

``costas_kernel`` is ``costas_loop_cc`` of order 2 (``error = re*im`` clipped to +-1).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._jit import JIT, JIT_EXACT

__all__ = ["costas_kernel", "fll_rrc_decimate_kernel", "phase_wrap", "reduce_phase", "roll_measure_kernel", "sincos_kernel"]

_TWO_PI = np.float32(2.0 * math.pi)
_INF32 = np.float32(np.inf)
_BIG_PHASE = np.float32(64.0 * math.pi)  # beyond it phase_wrap reduces with fmod (see there)
_HALF_PI = math.pi / 2.0
_TWO_OVER_PI = 2.0 / math.pi
_DELTA_MAX = np.float32(0.1)  # the NCO's series step (see fll_rrc_decimate_kernel)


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


@njit(**JIT_EXACT)
def reduce_phase(phase):
    """A phase beyond +-64*pi reduced modulo 2*pi (``fmod``), a non-finite one 0.

    Only reached from an overflowed loop (a float32 sample of 1e20 or more): there GNU
    Radio's ``phase_wrap`` loop, subtracting 2*pi from a phase that no longer changes, never
    ends. Compiled without fastmath so its tests of the phase are kept as written.
    """
    if math.isfinite(phase):
        return np.float32(np.fmod(np.float64(phase), 2.0 * math.pi))
    return np.float32(0.0)


@njit(**JIT, inline="always")
def phase_wrap(phase):
    """GNU Radio's ``phase_wrap`` (subtract or add 2*pi until within +-2*pi), for a float32 phase;
    beyond +-64*pi (an overflowed loop) :func:`reduce_phase` first. Inside that range the loop
    alone runs, as GNU Radio's does, so ordinary input is unchanged bit for bit."""
    if not abs(phase) < _BIG_PHASE:  # also true for NaN
        phase = reduce_phase(phase)
    while phase > _TWO_PI:
        phase -= _TWO_PI
    while phase < -_TWO_PI:
        phase += _TWO_PI
    return phase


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
        History length, at least ``max(len(rrc) - 1, len(be_p) + 1)``.
    be_p, be_q : float32[filter_size]
        Real and imaginary parts of the band-edge prototype ``t`` in window order (oldest first),
        ``filter_size >= 3``.
    rrc : float32[ntaps]
        RRC taps reversed (window order, oldest first).
    loop : float32[8]
        ``phase, freq, alpha, beta, max_freq, min_freq, nco_cos, nco_sin``: the loop state
        (phase, freq) and the NCO phasor ``exp(j*phase)`` that derotates the next sample are
        updated in place. A new loop starts with ``nco = (cos(phase), sin(phase))``.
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

    Notes
    -----
    The loop is serial: the phase of sample ``i+1`` depends on the error of sample ``i``. Three
    rewrites, exact in real arithmetic, keep the slow work off that dependency chain:

    * The error's dependence on the newest sample is linear: with the window sums ``A..D``
      taken over the older samples and ``w = x*exp(j*phase)``, the quadratic term of
      ``4*(A*B - C*D)`` cancels (its coefficient is ``p*q - q*p``), so
      ``error = E + cos(phase)*U + sin(phase)*V`` with ``E, U, V`` known before the NCO.
    * The two newest older samples enter the sums as scalars held in registers, so the
      33-tap dot products read only samples at least three steps old.
    * The NCO: GNU Radio computes ``sincos(phase)`` each sample. Since ``phase_new =
      phase + freq + (alpha+beta)*error`` (up to float32 rounding of the same order as
      ``sincosf``'s own error), ``exp(j*phase_new) = exp(j*(phase+freq)) * exp(j*delta)``
      with ``delta = (alpha+beta)*error``: the full ``sincos`` of ``phase+freq`` runs in
      parallel with the error, and only a degree-5 series in the small ``delta`` waits for it
      (truncation < 2e-9 for ``|delta| <= 0.1``; larger steps fall back to ``sincos`` of the
      updated phase). The phasor is rebuilt from the float32 ``phase`` every sample, so no
      error accumulates: it stays within a few 1e-7 of ``exp(j*phase)``.
    """
    n = x.shape[0]
    nb = be_p.shape[0]
    nr = rrc.shape[0]
    last = nb - 1
    phase = loop[0]
    freq = loop[1]
    alpha = loop[2]
    beta = loop[3]
    fmax = loop[4]
    fmin = loop[5]
    c = loop[6]
    s = loop[7]
    kappa = alpha + beta
    four = np.float32(4.0)
    # Taps of the samples at least three steps old, in a window of `last` padded with two
    # leading zeros (so the vectorised loop has the same length as the prototype minus one).
    pp = np.zeros(last, np.float32)
    qq = np.zeros(last, np.float32)
    for k in range(last - 2):
        pp[k + 2] = be_p[k]
        qq[k + 2] = be_q[k]
    p2 = be_p[last - 2]
    q2 = be_q[last - 2]
    p1 = be_p[last - 1]
    q1 = be_q[last - 1]
    p4 = four * be_p[last]
    q4 = four * be_q[last]
    wr1 = wr[hist - 1]
    wi1 = wi[hist - 1]
    wr2 = wr[hist - 2]
    wi2 = wi[hist - 2]
    n_out = 0
    for i in range(n):
        p = hist + i
        a_ = np.float32(0.0)
        b_ = np.float32(0.0)
        c_ = np.float32(0.0)
        d_ = np.float32(0.0)
        # Unsigned indices: numba then emits no negative-index wrap-around, and the loop
        # vectorises into contiguous loads (with signed ones it becomes gathers).
        ub = np.uint64(p - last - 2)
        for k in range(last):
            uk = ub + np.uint64(k)
            ar = wr[uk]
            ai = wi[uk]
            a_ += pp[k] * ar
            b_ += qq[k] * ai
            c_ += qq[k] * ar
            d_ += pp[k] * ai
        a_ += p2 * wr2 + p1 * wr1
        b_ += q2 * wi2 + q1 * wi1
        c_ += q2 * wr2 + q1 * wr1
        d_ += p2 * wi2 + p1 * wi1
        xr = x[i].real
        xi = x[i].imag
        f_ = p4 * b_ - q4 * d_
        g_ = q4 * a_ - p4 * c_
        u_ = xr * f_ + xi * g_
        v_ = xr * g_ - xi * f_
        e_ = four * (a_ * b_ - c_ * d_)
        sp, cp = sincos_kernel(np.float64(phase) + np.float64(freq))
        err = e_ + (c * u_ + s * v_)
        # A sample that overflowed float32: no correction (else freq is NaN for ever). Written as
        # a comparison: inside this fastmath kernel LLVM folded math.isfinite of this sum away.
        if not abs(err) < _INF32:
            err = np.float32(0.0)
        wr0 = xr * c - xi * s
        wi0 = xr * s + xi * c
        wr[p] = wr0
        wi[p] = wi0
        freq = freq + beta * err
        phase = phase_wrap(phase + freq + alpha * err)
        if freq > fmax:
            freq = fmax
        elif freq < fmin:
            freq = fmin
        dl = kappa * err
        if abs(dl) <= _DELTA_MAX:
            cpf = np.float32(cp)
            spf = np.float32(sp)
            z = dl * dl
            cd = np.float32(1.0) - z * (np.float32(0.5) - z * np.float32(1.0 / 24.0))
            sd = dl - dl * z * (np.float32(1.0 / 6.0) - z * np.float32(1.0 / 120.0))
            c = cpf * cd - spf * sd
            s = spf * cd + cpf * sd
        else:
            sn, cs = sincos_kernel(np.float64(phase))
            c = np.float32(cs)
            s = np.float32(sn)
        wr2 = wr1
        wi2 = wi1
        wr1 = wr0
        wi1 = wi0
        count += 1
        if count == decim:
            count = 0
            yr = np.float32(0.0)
            yi = np.float32(0.0)
            ub = np.uint64(p - nr + 1)
            for k in range(nr):
                uk = ub + np.uint64(k)
                yr += rrc[k] * wr[uk]
                yi += rrc[k] * wi[uk]
            out[n_out] = complex(yr, yi)
            out_freq[n_out] = freq
            n_out += 1
    # keep the last `hist` derotated samples for the next chunk
    for k in range(hist):
        wr[k] = wr[n + k]
        wi[k] = wi[n + k]
    loop[0] = phase
    loop[1] = freq
    loop[6] = c
    loop[7] = s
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
        if not abs(err) < _INF32:  # an overflowed sample: no correction (its clip would be inf - inf)
            err = np.float32(0.0)
        err = half * (abs(err + one) - abs(err - one))  # gr::branchless_clip(err, 1)
        freq = freq + beta * err
        phase = phase_wrap(phase + freq + alpha * err)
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
