"""numba kernels of the fast receiver (``rx_fast.py``): the decimating matched filter and despreading.

No checks here; ``rx_fast.py`` validates, owns the state and calls these on period windows.

The matched filter runs in two stages (a CIC-plus-compensator design):

1. :func:`cic_decimate` (or the unrolled :func:`cic4_decimate` for the default ``d1 = 4``): a
   second-order CIC (a triangle, ``box(d1) * box(d1)``) decimating the 2 MS/s input by ``d1`` to
   4 samples per chip, then :func:`deinterleave4` into 4 polyphase planes
   (``z[4*r + p] -> planes[re|im, p, r]``) so that stage 2 reads contiguous memory.
2. :func:`fir_poly4`: a short FIR at 4 samples per chip, least-squares fitted so that the cascade
   equals the RX root-raised-cosine (161 taps at 2 MS/s), evaluated only at chip instants. It loops
   over taps outside and chips inside, which vectorises.

:func:`despread_period` then derotates the chip-rate samples by the carrier estimate (the phasor
from :func:`rotate_chips`) and forms, in one pass, the correlations at lags -1, 0, +1, the coherent
off-peak window sum AERPAW's ``quality_db`` needs (a dot product with a precomputed weight
vector), and the sample power.

Array windows are sliced before the loops (``w = x[start:]``): indexing with ``start + i`` would
make numba keep its negative-index wrap-around check in the loop, which stops vectorisation.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._jit import JIT_CACHE_STABLE

__all__ = [
    "argmax_abs2", "cic4_decimate", "cic_decimate", "deinterleave4", "despread_period", "early_late",
    "fir_poly4", "period_kernel", "rotate_chips", "shifted_products", "track_periods",
]


@njit(**JIT_CACHE_STABLE)
def cic_decimate(xf, start, d1, cic, n_out, zf):
    """``z[m] = sum_k cic[k] * x[start + d1*m + k]`` for ``m < n_out`` (any ``d1``).

    Parameters
    ----------
    xf : float32[:]
        The input, complex64 viewed as interleaved float32 (``re0, im0, re1, ...``);
        complex samples ``start .. start + d1*(n_out - 1) + len(cic) - 1`` must exist.
    start : int
        Index (in complex samples) of the first input sample of the window.
    d1 : int
        Decimation factor.
    cic : float32[:]
        CIC taps.
    n_out : int
        Number of outputs.
    zf : float32[>= 2*n_out]
        Output, interleaved complex.
    """
    w = xf[2 * start:]
    nc = cic.shape[0]
    for m in range(n_out):
        b = 2 * d1 * m
        ar = np.float32(0.0)
        ai = np.float32(0.0)
        for k in range(nc):
            ar += cic[k] * w[b + 2 * k]
            ai += cic[k] * w[b + 2 * k + 1]
        zf[2 * m] = ar
        zf[2 * m + 1] = ai


@njit(**JIT_CACHE_STABLE)
def cic4_decimate(xf, start, n_out, zf):
    """:func:`cic_decimate` for ``d1 = 4`` and ``cic = [1, 2, 3, 4, 3, 2, 1]``, unrolled."""
    w = xf[2 * start:]
    for m in range(n_out):
        b = 8 * m
        zf[2 * m] = (w[b] + w[b + 12]) + 2 * (w[b + 2] + w[b + 10]) + 3 * (w[b + 4] + w[b + 8]) + 4 * w[b + 6]
        zf[2 * m + 1] = (w[b + 1] + w[b + 13]) + 2 * (w[b + 3] + w[b + 11]) + 3 * (w[b + 5] + w[b + 9]) \
            + 4 * w[b + 7]


@njit(**JIT_CACHE_STABLE)
def deinterleave4(zf, n_rows, planes):
    """``planes[0, p, r] = Re z[4r + p]``, ``planes[1, p, r] = Im z[4r + p]`` for ``r < n_rows``."""
    for r in range(n_rows):
        b = 8 * r
        for p in range(4):
            planes[0, p, r] = zf[b + 2 * p]
            planes[1, p, r] = zf[b + 2 * p + 1]


@njit(**JIT_CACHE_STABLE)
def fir_poly4(planes, g4, shift, n_out, y_re, y_im):
    """``y[j] = sum_{p, q} g4[p, q] * z[4*(j + q) + p + shift]`` for ``j < n_out`` (chip-rate FIR).

    ``shift = 0`` gives the chip instants, ``shift = 2`` the instants half a chip later (the
    early/late samples of the delay-locked loop) from the same stage-1 planes.

    Taps loop outside and chips inside (which vectorises), over blocks of 256 chips so that the
    block of ``y`` and the plane windows it reads stay in L1.

    Parameters
    ----------
    planes : float32[2, 4, >= n_out + Q - 1 + (shift > 0)]
        Stage-1 output from :func:`deinterleave4`.
    g4 : float32[4, Q]
        Stage-2 taps in polyphase order: ``g4[p, q] = g[4*q + p]``.
    shift : int
        Offset in stage-1 samples, 0..3.
    n_out : int
        Number of chip-rate outputs.
    y_re, y_im : float32[>= n_out]
        Output (overwritten).
    """
    nq = g4.shape[1]
    for j in range(n_out):
        y_re[j] = np.float32(0.0)
        y_im[j] = np.float32(0.0)
    for j0 in range(0, n_out, 256):
        m = min(256, n_out - j0)
        yr = y_re[j0: j0 + m]
        yi = y_im[j0: j0 + m]
        for p in range(4):
            plane = (p + shift) % 4
            row0 = j0 + (p + shift) // 4
            for q in range(nq):
                tap = g4[p, q]
                if tap == 0.0:
                    continue
                a = planes[0, plane, row0 + q: row0 + q + m]
                b = planes[1, plane, row0 + q: row0 + q + m]
                for j in range(m):
                    yr[j] += tap * a[j]
                    yi[j] += tap * b[j]


@njit(**JIT_CACHE_STABLE)
def rotate_chips(n, ph_re, ph_im, step_re, step_im, rot_re, rot_im):
    """``rot[i] = ph * step**i`` for ``i < n`` (the derotation phasor).

    Blocks of 64: ``step**i`` for ``i < 64`` once, then each block is its start phasor times that
    table (a vectorisable product). The recurrences run in float64 and the block phasor is
    renormalised, so over a 4099-chip period the phase error stays ~1e-12 rad.
    """
    inner_re = np.empty(64)
    inner_im = np.empty(64)
    cr = 1.0
    ci = 0.0
    for i in range(64):
        inner_re[i] = cr
        inner_im[i] = ci
        nr = cr * step_re - ci * step_im
        ci = cr * step_im + ci * step_re
        cr = nr
    s64_re = cr
    s64_im = ci
    o_re = ph_re
    o_im = ph_im
    for b0 in range(0, n, 64):
        m = min(64, n - b0)
        rr = rot_re[b0: b0 + m]
        ri = rot_im[b0: b0 + m]
        for i in range(m):
            rr[i] = o_re * inner_re[i] - o_im * inner_im[i]
            ri[i] = o_re * inner_im[i] + o_im * inner_re[i]
        nr = o_re * s64_re - o_im * s64_im
        ni = o_re * s64_im + o_im * s64_re
        mag = np.sqrt(nr * nr + ni * ni)
        o_re = nr / mag
        o_im = ni / mag


@njit(**JIT_CACHE_STABLE)
def despread_period(y_re, y_im, lead, n, chips, weights, rot_re, rot_im, d_re, d_im, out):
    """Derotate one period of chip-rate samples and form the sums the measurement needs.

    Sample ``i`` of the period (``-lead <= i < n + lead``, ``lead >= 1``) is ``y[lead + i]``; it is
    derotated by ``rot[lead + i]`` into ``d[lead + i]`` (kept for the CIR). Then, with
    ``s = chips`` and ``0 <= i < n``:

    * ``out[0:2] = c(-1) = sum_i s[i] d[i - 1]``, ``out[2:4] = c(0) = sum_i s[i] d[i]``,
      ``out[4:6] = c(+1) = sum_i s[i] d[i + 1]``,
    * ``out[6:8] = sum_i weights[i] d[i]`` (the coherent off-peak window sum),
    * ``out[8] = sum_i |d[i]|^2``,
    * ``out[9:11]``, ``out[11:13]``: ``c(0)`` over the first ``n // 2`` chips and over the rest.
    """
    total = n + 2 * lead
    for k in range(total):
        yr = y_re[k]
        yi = y_im[k]
        d_re[k] = yr * rot_re[k] - yi * rot_im[k]
        d_im[k] = yr * rot_im[k] + yi * rot_re[k]
    a_re = d_re[lead:]
    a_im = d_im[lead:]
    m_re = d_re[lead - 1:]
    m_im = d_im[lead - 1:]
    p_re = d_re[lead + 1:]
    p_im = d_im[lead + 1:]
    m1r = np.float32(0.0)
    m1i = np.float32(0.0)
    p1r = np.float32(0.0)
    p1i = np.float32(0.0)
    wr = np.float32(0.0)
    wi = np.float32(0.0)
    pw = np.float32(0.0)
    for i in range(n):
        s = chips[i]
        m1r += s * m_re[i]
        m1i += s * m_im[i]
        p1r += s * p_re[i]
        p1i += s * p_im[i]
        w = weights[i]
        ar = a_re[i]
        ai = a_im[i]
        wr += w * ar
        wi += w * ai
        pw += ar * ar + ai * ai
    half = n // 2
    h1r = np.float32(0.0)
    h1i = np.float32(0.0)
    for i in range(half):
        h1r += chips[i] * a_re[i]
        h1i += chips[i] * a_im[i]
    h2r = np.float32(0.0)
    h2i = np.float32(0.0)
    for i in range(half, n):
        h2r += chips[i] * a_re[i]
        h2i += chips[i] * a_im[i]
    out[0] = m1r
    out[1] = m1i
    out[2] = h1r + h2r
    out[3] = h1i + h2i
    out[4] = p1r
    out[5] = p1i
    out[6] = wr
    out[7] = wi
    out[8] = pw
    out[9] = h1r
    out[10] = h1i
    out[11] = h2r
    out[12] = h2i


@njit(**JIT_CACHE_STABLE)
def early_late(h_re, h_im, lead, n, chips, rot_re, rot_im, out):
    """Correlations half a chip late and early, from the half-chip samples ``h``.

    ``h[lead + i]`` is the matched-filter output half a chip after chip ``i``'s instant; it is
    derotated by ``rot[lead + i]`` (the caller corrects the constant half-chip phase). Then
    ``out[0:2] = c(+1/2) = sum_i s[i] h[i]`` and ``out[2:4] = c(-1/2) = sum_i s[i] h[i - 1]``.
    """
    a_re = h_re[lead:]
    a_im = h_im[lead:]
    b_re = h_re[lead - 1:]
    b_im = h_im[lead - 1:]
    r_re = rot_re[lead:]
    r_im = rot_im[lead:]
    q_re = rot_re[lead - 1:]
    q_im = rot_im[lead - 1:]
    lr = np.float32(0.0)
    li = np.float32(0.0)
    er = np.float32(0.0)
    ei = np.float32(0.0)
    for i in range(n):
        s = chips[i]
        xr = a_re[i] * r_re[i] - a_im[i] * r_im[i]
        xi = a_re[i] * r_im[i] + a_im[i] * r_re[i]
        lr += s * xr
        li += s * xi
        yr = b_re[i] * q_re[i] - b_im[i] * q_im[i]
        yi = b_re[i] * q_im[i] + b_im[i] * q_re[i]
        er += s * yr
        ei += s * yi
    out[0] = lr
    out[1] = li
    out[2] = er
    out[3] = ei


@njit(**JIT_CACHE_STABLE)
def period_kernel(xf, start, fast_cic, d1, cic, g4, lead, n, chips, weights, ph_re, ph_im, step_re, step_im,
                  with_early_late, zf, planes, y_re, y_im, h_re, h_im, rot_re, rot_im, d_re, d_im, out, out_el):
    """One tracked period in one call: stage 1, stage 2, the derotation phasor and
    :func:`despread_period`; with ``with_early_late`` also stage 2 half a chip late and
    :func:`early_late` (else ``out_el`` is NaN).

    ``start`` is the first input sample (complex index into ``xf``'s samples) of the window;
    ``fast_cic`` selects :func:`cic4_decimate` (``d1 = 4``, the default waveform). The scratch
    arrays are sized by the caller (``rx_fast.FastPeriodEngine``).
    """
    n_rows = planes.shape[2]
    n_z = 4 * n_rows
    n_y = n + 2 * lead
    if fast_cic:
        cic4_decimate(xf, start, n_z, zf)
    else:
        cic_decimate(xf, start, d1, cic, n_z, zf)
    deinterleave4(zf, n_rows, planes)
    fir_poly4(planes, g4, 0, n_y, y_re, y_im)
    rotate_chips(n_y, ph_re, ph_im, step_re, step_im, rot_re, rot_im)
    despread_period(y_re, y_im, lead, n, chips, weights, rot_re, rot_im, d_re, d_im, out)
    if with_early_late:
        fir_poly4(planes, g4, 2, n_y, h_re, h_im)
        early_late(h_re, h_im, lead, n, chips, rot_re, rot_im, out_el)
    else:
        for k in range(4):
            out_el[k] = np.nan


@njit(**JIT_CACHE_STABLE)
def shifted_products(spec, conj_code, bins, out):
    """``out[b, k] = spec[(k + bins[b]) mod n] * conj_code[k]`` (acquisition: one carrier bin per row).

    Shifting the period's spectrum by ``bins[b]`` bins derotates it by that many bins exactly
    (circularly); the product with the code's conjugate spectrum, inverse-transformed, is the
    circular correlation at every code phase for that bin.
    """
    n = spec.shape[0]
    for b in range(bins.shape[0]):
        sh = bins[b] % n
        row = out[b]
        first = n - sh
        head = spec[sh:]
        for k in range(first):
            row[k] = head[k] * conj_code[k]
        tail_code = conj_code[first:]
        tail = row[first:]
        for k in range(n - first):
            tail[k] = spec[k] * tail_code[k]


@njit(**JIT_CACHE_STABLE)
def argmax_abs2(corr, n_rows):
    """``(row, column, |corr[row, column]|^2)`` of the largest magnitude in ``corr[:n_rows]``."""
    best = -1.0
    br = 0
    bc = 0
    for r in range(n_rows):
        row = corr[r]
        for c in range(row.shape[0]):
            v = row[c]
            m = v.real * v.real + v.imag * v.imag
            if m > best:
                best = m
                br = r
                bc = c
    return br, bc, best


# ---------------------------------------------------------------------------------------------
# the tracking loop, many periods per call
# ---------------------------------------------------------------------------------------------
# state vector (float64) of track_periods, read and updated in place
ST_T_PRED, ST_RATE, ST_CFO, ST_PHASE, ST_LAST_START, ST_LAST_C0_RE, ST_LAST_C0_IM, ST_LAST_CFO, ST_MISSES, \
    ST_FRESH, ST_LAST_RHO, ST_INVALID = range(12)
ST_SIZE = 12
# parameter vector (float64)
PR_DLL, PR_DLL_RATE, PR_FLL, PR_TRACK_THR, PR_LOST_AFTER, PR_LOOP_SNR_REF, PR_RETIME_SNR, PR_CHIP_DISC_SNR, \
    PR_KAPPA, PR_FS, PR_SPS, PR_PRE, PR_POST, PR_GAIN_RX_DB, PR_MEAN_LEN = range(15)
PR_SIZE = 15
# result columns (float64)
RES_START, RES_POWER_DB, RES_QUALITY_DB, RES_SNR_DB, RES_CFO_HZ, RES_DELAY_CHIPS, RES_LOCKED, RES_VALID, \
    RES_SLOT = range(9)
RES_SIZE = 9


@njit(**JIT_CACHE_STABLE)
def _mf_into(xf, start, fast_cic, d1, cic, g4, n_y, zf, planes, y_re, y_im):
    """Stages 1 and 2 (on time) for the window starting at input sample *start*."""
    n_rows = planes.shape[2]
    if fast_cic:
        cic4_decimate(xf, start, 4 * n_rows, zf)
    else:
        cic_decimate(xf, start, d1, cic, 4 * n_rows, zf)
    deinterleave4(zf, n_rows, planes)
    fir_poly4(planes, g4, 0, n_y, y_re, y_im)


@njit(**JIT_CACHE_STABLE)
def _interp1(x, xp, fp):
    """``numpy.interp`` for one value (clamped at the ends)."""
    m = xp.shape[0]
    if not x > xp[0]:
        return fp[0]
    if not x < xp[m - 1]:
        return fp[m - 1]
    lo = 0
    hi = m - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    t = (x - xp[lo]) / (xp[hi] - xp[lo])
    return fp[lo] + t * (fp[hi] - fp[lo])


@njit(**JIT_CACHE_STABLE)
def _wrap(phase):
    return phase - 2.0 * np.pi * np.floor((phase + np.pi) / (2.0 * np.pi))


@njit(**JIT_CACHE_STABLE)
def _db20(v):
    return 20.0 * np.log10(v) if v > 0 else -np.inf


@njit(**JIT_CACHE_STABLE)
def _measure_slot(k, start, cfo, phase, need_el, pr, fast_cic, d1, cic, g4, lead, n, chips, weights,
                  zf, planes, y_re, y_im, h_re, h_im, have_h, rot_re, rot_im, d_re, d_im, out, out_el):
    """Derotate and despread the current period (stage-2 output in ``y``; ``h`` is computed here
    when needed and not yet done, ``have_h[0]``) into row *k* of ``d``; fills out/out_el."""
    sps = pr[PR_SPS]
    fs = pr[PR_FS]
    n_y = n + 2 * lead
    step = -2.0 * np.pi * cfo * sps / fs
    ph = -phase - lead * step
    rotate_chips(n_y, np.cos(ph), np.sin(ph), np.cos(step), np.sin(step), rot_re, rot_im)
    despread_period(y_re, y_im, lead, n, chips, weights, rot_re, rot_im, d_re[k], d_im[k], out)
    if need_el:
        if not have_h[0]:
            fir_poly4(planes, g4, 2, n_y, h_re, h_im)
            have_h[0] = True
        early_late(h_re, h_im, lead, n, chips, rot_re, rot_im, out_el)
        # the half chip's own carrier phase
        c = np.cos(0.5 * step)
        s = np.sin(0.5 * step)
        for i in range(2):
            re = out_el[2 * i] * c - out_el[2 * i + 1] * s
            im = out_el[2 * i] * s + out_el[2 * i + 1] * c
            out_el[2 * i] = re
            out_el[2 * i + 1] = im


@njit(**JIT_CACHE_STABLE)
def track_periods(xf, base, end, st, pr, fast_cic, d1, cic, g4, lead, n, chips, weights,
                  cfo_grid, cfo_gain, disc_value, disc_eps, disc1_value, disc1_eps,
                  zf, planes, y_re, y_im, h_re, h_im, rot_re, rot_im, d_re, d_im, res):
    """Track consecutive periods of ``xf`` (stream indices ``base .. end``) until the data run out,
    ``res`` is full, or lock is lost; return the number of periods written to ``res``.

    Per period: filter at the code start the loops predict, despread, update the loops (all of
    the receiver's per-period work, so Python is entered once per ``len(res)`` periods). It is
    single-threaded on purpose: on a shared 2-core machine a parallel region waits for its
    slowest thread (measured: 10x slower under load), and the pipeline's other stages own the
    other core. ``st`` (state) and ``pr`` (parameters) use the ``ST_*``/``PR_*`` layouts of this module;
    row ``k`` of ``res`` uses the ``RES_*`` columns (``RES_SLOT``: the row of ``d`` that holds the
    period's despread samples, for its CIR). The filter scratch (``zf``, ``planes``, ``y``, ``h``)
    is one period's, reused so that it stays in cache.
    """
    slots = res.shape[0]
    sps = pr[PR_SPS]
    fs = pr[PR_FS]
    pre = int(pr[PR_PRE])
    post = int(pr[PR_POST])
    margin = int(sps)
    n_y = n + 2 * lead
    have_h = np.zeros(1, dtype=np.bool_)
    out = np.empty(13, dtype=np.float32)
    out_el = np.empty(4, dtype=np.float32)
    count = 0
    for k in range(slots):
        start = int(np.floor(st[ST_T_PRED] + 0.5))
        if start - pre - margin < base or start + post + margin > end:
            break
        _mf_into(xf, start - pre - base, fast_cic, d1, cic, g4, n_y, zf, planes, y_re, y_im)
        have_h[0] = False
        # carrier phase reference at this code start, continuous from the last one
        if not np.isnan(st[ST_LAST_START]):
            st[ST_PHASE] = _wrap(st[ST_PHASE] + 2.0 * np.pi * st[ST_CFO] * (start - st[ST_LAST_START]) / fs)
        need_el = not st[ST_LAST_RHO] >= pr[PR_CHIP_DISC_SNR]
        _measure_slot(k, start, st[ST_CFO], st[ST_PHASE], need_el, pr, fast_cic, d1, cic, g4, lead, n, chips,
                      weights, zf, planes, y_re, y_im, h_re, h_im, have_h, rot_re, rot_im, d_re, d_im, out, out_el)
        row = res[count]
        row[RES_SLOT] = k
        # a non-finite sample anywhere in the window (lags -1/+1 and the early/late pair included,
        # not only c(0)) makes the period invalid: its discriminator would steer the loops on NaN
        valid = _finite_out(out, out_el, need_el)
        c0r = np.float64(out[2])
        c0i = np.float64(out[3])
        pw = np.float64(out[8])
        c0_abs2 = 0.0
        detected = False
        eps = 0.0
        if valid:
            c0_abs2 = c0r * c0r + c0i * c0i
            rho = c0_abs2 / pw if pw > 0 else 0.0
            detected = rho >= pr[PR_TRACK_THR]
            if detected:
                eps = _code_error(out, out_el, need_el, disc_value, disc_eps, disc1_value, disc1_eps)
                if abs(eps) * sps > 2.0 and (st[ST_FRESH] > 0 or rho >= pr[PR_RETIME_SNR]):
                    # far from the chip instant (just acquired, or a jump seen clearly): redo this
                    # period on time and restart the code loop there
                    new_start = int(np.floor(start + eps * sps + 0.5))
                    if new_start - pre - margin >= base and new_start + post + margin <= end:
                        st[ST_PHASE] = _wrap(st[ST_PHASE] + 2.0 * np.pi * st[ST_CFO] * (new_start - start) / fs)
                        start = new_start
                        st[ST_T_PRED] = float(start)
                        _mf_into(xf, start - pre - base, fast_cic, d1, cic, g4, n_y, zf, planes, y_re, y_im)
                        have_h[0] = False
                        _measure_slot(k, start, st[ST_CFO], st[ST_PHASE], need_el, pr, fast_cic, d1, cic, g4,
                                      lead, n, chips, weights, zf, planes, y_re, y_im, h_re, h_im, have_h, rot_re,
                                      rot_im, d_re, d_im, out, out_el)
                        valid = _finite_out(out, out_el, need_el)
                        c0r = np.float64(out[2])
                        c0i = np.float64(out[3])
                        pw = np.float64(out[8])
                        c0_abs2 = c0r * c0r + c0i * c0i
                        rho = c0_abs2 / pw if pw > 0 else 0.0
                        detected = valid and rho >= pr[PR_TRACK_THR]
                        eps = _code_error(out, out_el, need_el, disc_value, disc_eps, disc1_value, disc1_eps) \
                            if detected else 0.0
        if not valid:
            # reported (NaN, not locked) and coasted through: a miss, the loops keep their state
            st[ST_INVALID] += 1
            st[ST_MISSES] += 1
            st[ST_LAST_C0_RE] = np.nan
            st[ST_LAST_RHO] = 0.0
            st[ST_LAST_START] = start
            st[ST_T_PRED] += st[ST_RATE]
            row[RES_START] = start
            for c in range(RES_POWER_DB, RES_LOCKED):
                row[c] = np.nan
            row[RES_LOCKED] = 0.0
            row[RES_VALID] = 0.0
            count += 1
            if st[ST_MISSES] >= pr[PR_LOST_AFTER]:
                break
            continue
        cfo_used = st[ST_CFO]
        st[ST_FRESH] = 0.0
        snr_db = _snr_db(c0_abs2, pw, n)
        if np.isfinite(snr_db):
            st[ST_LAST_RHO] = n * 10.0 ** (snr_db / 10.0)
        else:
            st[ST_LAST_RHO] = np.inf if snr_db > 0 else 0.0
        if detected:
            st[ST_MISSES] = 0.0
            weight = rho / (rho + pr[PR_LOOP_SNR_REF])  # noisy periods move the loops less
            err = start + eps * sps - st[ST_T_PRED]
            st[ST_T_PRED] += pr[PR_DLL] * weight * err
            st[ST_RATE] += pr[PR_DLL_RATE] * weight * err
            if not np.isnan(st[ST_LAST_C0_RE]) and not np.isnan(st[ST_LAST_START]):
                dt = (start - st[ST_LAST_START]) / fs
                zr = c0r * st[ST_LAST_C0_RE] + c0i * st[ST_LAST_C0_IM]
                zi = c0i * st[ST_LAST_C0_RE] - c0r * st[ST_LAST_C0_IM]
                f_hat = 0.5 * (st[ST_LAST_CFO] + cfo_used) + np.arctan2(zi, zr) / (2.0 * np.pi * dt)
                st[ST_CFO] = cfo_used + pr[PR_FLL] * weight * (f_hat - cfo_used)
            st[ST_LAST_C0_RE] = c0r
            st[ST_LAST_C0_IM] = c0i
        else:
            st[ST_MISSES] += 1
            st[ST_LAST_C0_RE] = np.nan
        st[ST_LAST_CFO] = cfo_used
        st[ST_LAST_START] = start
        locked = st[ST_MISSES] < pr[PR_LOST_AFTER]
        kappa = pr[PR_KAPPA] / _interp1(cfo_used, cfo_grid, cfo_gain)
        sr = np.float64(out[0]) + c0r + np.float64(out[4])
        si = np.float64(out[1]) + c0i + np.float64(out[5])
        peak = np.sqrt(sr * sr + si * si) * kappa
        mean = np.sqrt(np.float64(out[6]) ** 2 + np.float64(out[7]) ** 2) * kappa / pr[PR_MEAN_LEN]
        row[RES_START] = start
        row[RES_POWER_DB] = _db20(peak) - pr[PR_GAIN_RX_DB]
        row[RES_QUALITY_DB] = _db20(peak) - _db20(mean)
        row[RES_SNR_DB] = snr_db
        row[RES_CFO_HZ] = cfo_used
        delay = (start + eps * sps) / sps
        row[RES_DELAY_CHIPS] = delay - n * np.floor(delay / n)
        row[RES_LOCKED] = 1.0 if locked else 0.0
        row[RES_VALID] = 1.0
        count += 1
        st[ST_T_PRED] += st[ST_RATE]
        if not locked:
            break
    return count


@njit(**JIT_CACHE_STABLE)
def _finite_out(out, out_el, early_late_on):
    """Whether every correlation the period's measurement and loops use is finite."""
    for i in range(9):  # c(-1), c(0), c(+1), the off-peak sum, the sample power
        if not np.isfinite(out[i]):
            return False
    if early_late_on:
        for i in range(4):
            if not np.isfinite(out_el[i]):
                return False
    return True


@njit(**JIT_CACHE_STABLE)
def _code_error(out, out_el, early_late_on, disc_value, disc_eps, disc1_value, disc1_eps):
    """Code-phase error (chips, late positive) from the half-chip or the chip-spaced discriminator."""
    c0r = np.float64(out[2])
    c0i = np.float64(out[3])
    den = c0r * c0r + c0i * c0i
    if not den > 0:
        return 0.0
    if early_late_on:
        dr = np.float64(out_el[0]) - np.float64(out_el[2])
        di = np.float64(out_el[1]) - np.float64(out_el[3])
        return _interp1((dr * c0r + di * c0i) / den, disc_value, disc_eps)
    dr = np.float64(out[4]) - np.float64(out[0])
    di = np.float64(out[5]) - np.float64(out[1])
    return _interp1((dr * c0r + di * c0i) / den, disc1_value, disc1_eps)


@njit(**JIT_CACHE_STABLE)
def _snr_db(c0_abs2, power_sum, n):
    """Es/N0 (dB) from the peak and the sample power of one period."""
    p_y = power_sum / n
    signal = (c0_abs2 / (n * n) - p_y / n) / (1.0 - 1.0 / n)
    noise = p_y - signal
    if not noise > 0:
        return np.inf if signal > 0 else np.nan
    if not signal > 0:
        return -np.inf
    return 10.0 * np.log10(signal / noise)
