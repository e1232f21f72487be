"""numba kernels of the IQ fidelity (no checks here): generating a block's gain grid from the
large-scale nodes (``iq_grid_kernel``, ``iq_finish_kernel``, ``compose_gain_kernel``,
``noise_sigma_kernel``; their plain-numpy reference is ``Link``'s own numpy path,
``use_kernels = False``) and applying it to complex64 IQ (``apply_channel_kernel``,
``apply_channel_rot``).

The rest of the IQ fidelity's kernels live beside this module: the large scale at the nodes
(``_kernels_scale``), the dropout and loss-of-lock state machines (``_kernels_state``), a
vectorisable sine and cosine (``_kernels_trig``) and the one call per block that strings them
together (``_kernels_block``). The public wrapper is :meth:`channel.link.Link.apply_iq`;
plain-numpy references of every kernel live in ``tests/test_channel_kernels*.py``.

Noise is drawn inside the kernel from a counter-based generator (SplitMix64 of
``seed + counter * golden``, one 64-bit draw per complex sample), so a stream processed in
chunks equals the stream processed at once, and the numpy reference reproduces it exactly.
Each Gaussian is the Irwin-Hall sum of four bytes of that draw (bytes 0-3 for I, 4-7 for Q),
scaled to unit variance: 1021 levels, tails ending at 3.46 sigma, which a receiver integrating
thousands of samples cannot tell from Gaussian; one draw instead of two, and a sample loop
that LLVM vectorises (AVX2: four samples at a time), keep the kernel near 200 MS/s with every
effect on.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from sounder._jit import JIT, JIT_EXACT

from ._kernels_trig import sincos as _sincos
from .fading import FAR_ORIGIN_S

__all__ = [
    "GOLDEN",
    "NORMAL_SCALE",
    "apply_channel_kernel",
    "apply_channel_rot",
    "compose_gain_kernel",
    "iq_finish_kernel",
    "decorrelated_sigma_kernel",
    "iq_grid_kernel",
    "noise_sigma_kernel",
    "phasor_table",
    "splitmix64_normal_pair",
]

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_MASK8 = np.uint64(0xFF)
# sum of four U{0..255} bytes: mean 510, variance 4 * (256^2 - 1) / 12
NORMAL_SCALE = 1.0 / math.sqrt(4.0 * (256.0 ** 2 - 1.0) / 12.0)
_NORMAL_MEAN = 510.0
_DB20_TO_LN = math.log(10.0) / 20.0


@njit(**JIT)
def _mix(z):
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(**JIT)
def _bytes_normal(z):
    s = ((z & _MASK8) + ((z >> np.uint64(8)) & _MASK8) + ((z >> np.uint64(16)) & _MASK8)
         + ((z >> np.uint64(24)) & _MASK8))
    return (float(s) - _NORMAL_MEAN) * NORMAL_SCALE


@njit(**JIT)
def splitmix64_normal_pair(seed, counter):
    """Two unit-variance normals for sample ``counter`` of stream ``seed`` (real, imaginary)."""
    z = _mix(seed + (counter + np.uint64(1)) * GOLDEN)
    return _bytes_normal(z), _bytes_normal(z >> np.uint64(32))


_L8 = np.uint64(0x00FF00FF00FF00FF)
_L16 = np.uint64(0x0000FFFF0000FFFF)
_L32 = np.uint64(0xFFFFFFFF)


@njit(**JIT)
def _apply_run(xr, xi, yr, yi, m, mu_s, dmu, ar, ai, br, bi, rot_re, rot_im, sig, zbase, clip):
    """``m`` samples of one grid segment over which the delay's whole part stays the same
    (``mu_s``: the first one's fraction), planar float64 (``xr[j + 1]`` is the input at sample
    ``j``'s delay, ``xr[j]`` the one before it). The arrays start at the run's first sample, so the
    loop starts at 0 (from an offset it ran 15-25 % slower, measured).

    Nothing is carried from sample to sample, so LLVM vectorises the loop; the two Irwin-Hall
    byte sums of the SplitMix64 draw are formed side by side in 16- then 32-bit lanes (the same
    integers as four separate byte sums).
    """
    for j in range(m):
        mu = min(max(mu_s + j * dmu, 0.0), 1.0)  # in [0, 1) but for rounding at the run's ends
        a = xr[j + 1]
        b = xi[j + 1]
        u0 = a + mu * (xr[j] - a)
        u1 = b + mu * (xi[j] - b)
        # c = (g0 + j dg) e^{j p0} rot[j], with (A, B) = (g0, dg) e^{j p0} per segment
        gr = ar + j * br
        gi = ai + j * bi
        cr = gr * rot_re[j] - gi * rot_im[j]
        ci = gr * rot_im[j] + gi * rot_re[j]
        re = u0 * cr - u1 * ci
        im = u0 * ci + u1 * cr
        z = _mix(zbase + np.uint64(j) * GOLDEN)
        t = (z & _L8) + ((z >> np.uint64(8)) & _L8)
        s = (t & _L16) + ((t >> np.uint64(16)) & _L16)
        re += sig * ((np.float64(np.int32(s & _L32)) - _NORMAL_MEAN) * NORMAL_SCALE)
        im += sig * ((np.float64(np.int32(s >> np.uint64(32))) - _NORMAL_MEAN) * NORMAL_SCALE)
        yr[j] = min(max(re, -clip), clip)
        yi[j] = min(max(im, -clip), clip)


@njit(**JIT)
def _whole_delay(d_s, j, dmu):
    """The whole part of sample ``j``'s delay from the segment's ``d_s``, not yet wrapped (monotonic
    in ``j``: runs of one whole part are intervals)."""
    return math.floor(d_s + j * dmu)


@njit(**JIT)
def _run_end(d_s, j0, m, dmu, whole):
    """The first sample after ``j0`` (at most ``m``) whose delay has another whole part (bisection)."""
    if _whole_delay(d_s, m - 1, dmu) == whole:
        return m
    lo, hi = j0, m - 1  # whole at lo, another at hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _whole_delay(d_s, mid, dmu) == whole:
            lo = mid
        else:
            hi = mid
    return hi


@njit(**JIT)
def _load_run(x, ring, counter0, first, count, xr, xi):
    """``xr[q], xi[q] = `` input sample ``first + q`` of the block for ``q < count`` (``< 0``:
    from the ring of earlier ones; before the stream's first sample, zero)."""
    if first >= 0:
        for q in range(count):
            v = x[first + q]
            xr[q] = v.real
            xi[q] = v.imag
        return
    mask = ring.size - 1
    for q in range(count):
        s = first + q
        if s >= 0:
            v = x[s]
        elif np.int64(counter0) + s >= 0:
            v = ring[(np.int64(counter0) + s) & mask]
        else:
            v = np.complex64(0.0)
        xr[q] = v.real
        xi[q] = v.imag


@njit(**JIT)
def phasor_table(grid_step, dphase, rot_re, rot_im):
    """``rot[j] = e^{j j dphase}`` for ``j < grid_step`` (a link's carrier offset is fixed: built once)."""
    for j in range(grid_step):
        rot_re[j] = math.cos(j * dphase)
        rot_im[j] = math.sin(j * dphase)


@njit(**JIT)
def apply_channel_rot(x, out, state, ring, gain_re, gain_im, grid_step, dmu, dphase, rot_re, rot_im, sigma, seed,
                      counter0, clip, end_at_n=False):
    """:func:`apply_channel_kernel` with the phasor table ``rot`` (:func:`phasor_table`) given."""
    n = x.size
    d0 = state[0]
    phase = state[1]
    iwrap = ring.size - 2 if ring.size > 2 else 1  # a sample and its neighbour stay in the ring
    wrap = float(iwrap)
    lim = clip if clip > 0.0 else math.inf
    xr = np.empty(grid_step + 1)
    xi = np.empty(grid_step + 1)
    yr = np.empty(grid_step)
    yi = np.empty(grid_step)
    k = 0
    while k * grid_step < n:
        start = k * grid_step
        m = min(grid_step, n - start)
        d_s = d0 + start * dmu
        d_s -= wrap * math.floor(d_s / wrap)
        g0r = gain_re[k]
        g0i = gain_im[k]
        # the segment's length: a partial last one ends at sample n on Link's grid (end_at_n)
        seg = m if end_at_n else grid_step
        dgr = (gain_re[k + 1] - g0r) / seg
        dgi = (gain_im[k + 1] - g0i) / seg
        p = phase + start * dphase
        p0r = math.cos(p)
        p0i = math.sin(p)
        ar, ai = g0r * p0r - g0i * p0i, g0r * p0i + g0i * p0r
        br, bi = dgr * p0r - dgi * p0i, dgr * p0i + dgi * p0r
        # sigma = 0 adds exact zeros: no branch, the same code for a noiseless link
        zbase = seed + (counter0 + np.uint64(start) + np.uint64(1)) * GOLDEN
        # runs of one whole delay: one run per segment but where the whole part steps (every
        # 1 / |dmu| samples)
        j0 = 0
        while j0 < m:
            whole = _whole_delay(d_s, j0, dmu)
            j1 = _run_end(d_s, j0, m, dmu, whole)
            back = whole % iwrap  # the delay wraps into [0, wrap): so do the samples it reads back
            _load_run(x, ring, counter0, start + j0 - back - 1, j1 - j0 + 1, xr, xi)
            mu_s = (d_s - whole) + j0 * dmu
            _apply_run(xr, xi, yr[j0:], yi[j0:], j1 - j0, mu_s, dmu, ar + j0 * br, ai + j0 * bi, br, bi, rot_re[j0:],
                       rot_im[j0:], sigma[k], zbase + np.uint64(j0) * GOLDEN, lim)
            j0 = j1
        for j in range(m):
            out[start + j] = complex(yr[j], yi[j])
        k += 1
    end_d = d0 + n * dmu
    state[0] = end_d - wrap * math.floor(end_d / wrap)
    end = phase + n * dphase
    state[1] = end - 2.0 * math.pi * math.floor(end / (2.0 * math.pi))
    # the ring keeps the last input samples at their stream index modulo its size, as many as the
    # next block can reach back: floor(delay) + 2 while the delay grows (the block's own samples
    # serve the rest), all of them while it falls (it wraps up to ring.size - 2); two slice
    # copies, not a masked store per sample (that cost ~10 % of a 20-ppm link's 16,384-sample block)
    reach = ring.size if dmu < 0.0 else int(state[0]) + 3
    count = min(n, ring.size, reach)
    first = n - count
    pos = (np.int64(counter0) + first) & (ring.size - 1)
    head = min(count, ring.size - pos)
    ring[pos:pos + head] = x[first:first + head]
    ring[:count - head] = x[first + head:n]


@njit(**JIT)
def apply_channel_kernel(x, out, state, ring, gain_re, gain_im, grid_step, dmu, dphase, sigma, seed, counter0, clip,
                         end_at_n=False):
    """Apply one block of a channel realisation.

    Parameters
    ----------
    x, out : complex64[:]
        Input and output blocks (same length; may not alias).
    state : float64[2]
        ``[delay, phase]``: the delay in samples (in ``[0, wrap)``) and the carrier phase;
        updated in place (the samples before the block are in ``ring``).
    ring : complex64[:]
        The last ``ring.size`` input samples (a power of two, at least 2), each at its stream
        index modulo ``ring.size``; updated in place. Its size sets where the delay wraps:
        ``ring.size - 2`` samples, or 1 for a two-sample ring, which keeps a fractional delay
        only.
    gain_re, gain_im : float64[:]
        Complex channel gain at samples ``0, grid_step, 2 grid_step, ...`` (at least
        ``ceil(n / grid_step) + 1`` points); linear interpolation between them. With
        ``end_at_n`` the last point lies at sample ``n`` instead (``Link``'s grid: points at
        ``min(i grid_step, n)``), so a partial last segment reaches it at the block's end.
    grid_step : int
    dmu : float
        Delay change per sample (the sample-clock offset), ``|dmu| < 1``.
    dphase : float
        Carrier phase step per sample (carrier offset plus Doppler), radians.
    sigma : float64[:]
        Noise standard deviation per real component, one value per grid segment (the noise
        level may move from one sounder period to the next).
    seed, counter0 : uint64
        Noise stream and the index of this block's first sample in it (also the ring's index).
    clip : float
        Clipping level per rail (0: off).
    end_at_n : bool
        Where the last gain point lies: at sample ``n`` (True) or at ``ceil(n / grid_step)
        grid_step`` (False, the default); the slope of a partial last segment follows.

    Notes
    -----
    Sample ``i`` is ``((1 - mu_i) x[i - k_i] + mu_i x[i - k_i - 1]) g_i e^{j(phase + i dphase)} +
    noise``, clipped, with the delay ``d_i = (delay + i dmu) mod wrap``, ``k_i`` its whole part
    and ``mu_i`` its fraction; input before the stream's first sample is zero. The delay
    accumulates, as a sample-clock offset does, until it wraps (every ``wrap / |dmu|`` samples);
    a negative offset starts at ``wrap``, a latency of ``wrap`` samples. Each grid segment is
    processed in planar float64 buffers with nothing carried from sample to sample, so the loop
    vectorises (about 1.5x the scalar loop); ``Link`` builds the phasor table once and calls
    :func:`apply_channel_rot`.
    """
    seg = min(grid_step, max(x.size, 1))
    rot_re = np.empty(grid_step)
    rot_im = np.empty(grid_step)
    phasor_table(seg, dphase, rot_re, rot_im)
    apply_channel_rot(x, out, state, ring, gain_re, gain_im, grid_step, dmu, dphase, rot_re, rot_im, sigma, seed,
                      counter0, clip, end_at_n)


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
        for k in range(cos_angles.size):  # vectorised: _kernels_trig.sincos
            sn, cs = _sincos(c * cos_angles[k] + phases[k])
            sr += cs
            si += sn
        h_re[i] = los_amp + diffuse_amp * sr
        h_im[i] = diffuse_amp * si
    j = 0
    for i in range(amp_db.size):
        mag = math.exp(amp_db[i] * _DB20_TO_LN)  # 10^(amp / 20)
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


# ---- interpolated from the large-scale nodes (apply_iq's per-block gain grid) ----------------
# Kernels whose results decide a sounder-period index (the floor of a time) use JIT_EXACT (see
# sounder/_jit.py): a block that ends exactly on a period boundary must not put its last grid
# point in the other period.


@njit(**JIT)
def _interp(x, xp, fp):
    """``numpy.interp(x, xp, fp)`` for one value (ends held)."""
    m = xp.size
    if x <= xp[0]:
        return fp[0]
    if x >= xp[m - 1]:
        return fp[m - 1]
    lo, hi = 0, m - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    if x == xp[lo]:
        return fp[lo]
    return (fp[hi] - fp[lo]) / (xp[hi] - xp[lo]) * (x - xp[lo]) + fp[lo]


@njit(**JIT_EXACT)
def iq_grid_kernel(n, t0, t1, grid_step, fading_step, drop_step, period_s, fs_hz, node_t, node_amp, node_dop,
                   node_maxdop, node_speed, node_turn, node_elev, los0, fad0, idx, t_fine, amp, f_los, los,
                   f_idx, f_cycles, d_t, d_speed, d_turn, per, first, first_elev):
    """Everything of an ``n``-sample block's gain grid that is interpolated from the large-scale nodes.

    Parameters
    ----------
    n : int
        Block length; the fine grid has ``k = ceil(n / grid_step) + 1`` points at sample
        ``min(i grid_step, n)``, time ``t0 + (idx / n)(t1 - t0)``.
    fading_step, drop_step : int
        Samples between fading evaluations and between dropout evaluations.
    period_s, fs_hz : float
        Sounder period and sample rate.
    node_t, node_amp, node_dop, node_maxdop, node_speed, node_turn, node_elev : float64[:]
        The large-scale nodes (increasing ``node_t``), interpolated linearly.
    los0, fad0 : float
        LOS Doppler cycles and fading cycles at the block's start (``fad0`` NaN: start the fading
        as if at this Doppler since t = 0).
    idx, t_fine, amp, f_los, los : float64[k]
        Out: the fine grid, its large-scale gain (dB), LOS Doppler and integrated LOS cycles.
    f_idx, f_cycles : float64[m]
        Out: fading points ``0, fading_step, ..., n`` and their integrated maximum-Doppler cycles
        (``m = ceil(n / fading_step) + 1``; size 0: no fading).
    d_t, d_speed, d_turn : float64[ceil(n / drop_step)]
        Out: the dropout evaluation times and the speed and turn rate there (size 0: none).
    per, first : int64[k]
        Out: the sounder period of each fine point, and the fine index of each distinct period.
    first_elev : float64[k]
        Out: the elevation at each distinct period's first point.

    Returns
    -------
    n_periods : int
        How many distinct periods ``first`` and ``first_elev`` hold.
    """
    k = idx.size
    span = t1 - t0
    n_per = 0
    for i in range(k):
        idx[i] = float(min(i * grid_step, n))
        t_fine[i] = t0 + (idx[i] / n) * span
        amp[i] = _interp(t_fine[i], node_t, node_amp)
        f_los[i] = _interp(t_fine[i], node_t, node_dop)
        per[i] = np.int64(math.floor(t_fine[i] / period_s))
        if i == 0 or per[i] != per[i - 1]:
            first[n_per] = i
            first_elev[n_per] = _interp(t_fine[i], node_t, node_elev)
            n_per += 1
    acc = 0.0
    los[0] = los0
    for i in range(1, k):
        acc += 0.5 * (f_los[i] + f_los[i - 1]) * ((idx[i] - idx[i - 1]) / fs_hz)
        los[i] = los0 + acc
    m = f_idx.size
    if m > 0:
        prev = 0.0
        acc = 0.0
        for i in range(m):
            f_idx[i] = float(min(i * fading_step, n))
            fm = _interp(t0 + (f_idx[i] / n) * span, node_t, node_maxdop)
            if i == 0:
                if math.isnan(fad0):  # fading.start_cycles
                    c0 = fm * t0 if abs(t0) < FAR_ORIGIN_S else 0.0
                else:
                    c0 = fad0
                f_cycles[0] = c0
            else:
                acc += 0.5 * (fm + prev) * ((f_idx[i] - f_idx[i - 1]) / fs_hz)
                f_cycles[i] = c0 + acc
            prev = fm
    for i in range(d_t.size):
        d_t[i] = t0 + ((i * drop_step) / n) * span
        d_speed[i] = _interp(d_t[i], node_t, node_speed)
        d_turn[i] = _interp(d_t[i], node_t, node_turn)
    return n_per


@njit(**JIT)
def iq_finish_kernel(amp, idx, dropped_c, drop_step, depth_db, per, loss_per, los, f_idx, f_cycles, cos_angles,
                     phases, los_amp, diffuse_amp, out_re, out_im, out_dropped, decorrelate, out_spread):
    """Apply the dropouts and the loss of lock to ``amp`` (dB, in place), then compose the complex gain.

    ``dropped_c[j]`` holds from sample ``j drop_step`` (empty: no dropouts; the last one holds to
    the end); ``loss_per`` is the loss of lock of each distinct period of ``per`` in order (empty:
    none). The rest are :func:`compose_gain_kernel`'s arguments; ``out_dropped`` gets the dropout
    state of each fine point. ``out_spread`` gets, with ``decorrelate``, the power gain (linear)
    of the energy those losses took from the coherent gain, ``10^(a/10) (1 - 10^(-l/10))`` with
    ``a`` the gain before and ``l`` the loss (0 without ``decorrelate``).
    """
    nd = dropped_c.size
    j = 0
    for i in range(amp.size):
        before = amp[i]
        d = False
        if nd > 0:
            d = dropped_c[min(int(idx[i] // drop_step), nd - 1)]
            if d:
                amp[i] = amp[i] - depth_db
        out_dropped[i] = d
        if loss_per.size > 0:
            if i > 0 and per[i] != per[i - 1]:
                j += 1
            amp[i] = amp[i] - loss_per[j]
        out_spread[i] = 0.0
        if decorrelate and amp[i] < before:
            out_spread[i] = 10.0 ** (before / 10.0) * -math.expm1((amp[i] - before) * (math.log(10.0) / 10.0))
    compose_gain_kernel(amp, los, idx, f_idx, f_cycles, cos_angles, phases, los_amp, diffuse_amp, out_re, out_im)



@njit(**JIT)
def decorrelated_sigma_kernel(x, grid_step, spread, sigma):
    """Add to each segment's noise (``sigma``, per real component, in place) the decorrelated
    part of the signal: ``spread[s]`` (linear power gain at the segment's first grid point)
    times the mean ``|x|^2`` of the segment's samples, as a variance per complex sample."""
    n = x.size
    for s in range(sigma.size):
        if spread[s] <= 0.0:
            continue
        a = s * grid_step
        b = min(a + grid_step, n)
        if b <= a:
            continue
        acc = 0.0
        for i in range(a, b):
            re, im = np.float64(x[i].real), np.float64(x[i].imag)
            acc += re * re + im * im
        sigma[s] = math.sqrt(sigma[s] * sigma[s] + 0.5 * spread[s] * acc / (b - a))


@njit(**JIT_EXACT)
def noise_sigma_kernel(counter0, grid_step, fs_hz, period_s, jitter_db, noise_db, out, origin_s=0.0):
    """Noise standard deviation per real component of each grid segment of a block.

    Segment ``s`` starts at stream sample ``counter0 + s grid_step`` (float), at stream time
    ``origin_s + (counter0 + s grid_step) / fs_hz`` (``origin_s``: the time of sample 0); its
    level is ``noise_db`` plus the jitter of the sounder period holding that time,
    ``jitter_db[period % jitter_db.size]`` (empty table: no jitter), as a variance per complex
    sample: ``sigma = sqrt(10^(level / 10) / 2)``.
    """
    m = jitter_db.size
    for s in range(out.size):
        level = noise_db
        if m > 0:
            t = origin_s + (counter0 + s * grid_step) / fs_hz
            level = noise_db + jitter_db[np.int64(math.floor(t / period_s)) % m]
        out[s] = math.sqrt(10.0 ** (level / 10.0) / 2.0)
