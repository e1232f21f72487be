"""numba kernels of the IQ fidelity (no checks here): generating a block's gain grid from a
channel realisation (``large_scale_kernel``, ``iq_grid_kernel``, ``iq_finish_kernel``,
``noise_sigma_kernel``; their plain-numpy reference is ``Link``'s own numpy path,
``use_kernels = False``) and applying it to complex64 IQ (``apply_channel_kernel``).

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

import cmath
import math

import numpy as np
from numba import njit

from sounder._jit import JIT, JIT_EXACT

__all__ = [
    "GOLDEN",
    "NODE_COLUMNS",
    "NORMAL_SCALE",
    "PATTERN_DIPOLE",
    "PATTERN_ISOTROPIC",
    "PATTERN_TABLE",
    "apply_channel_kernel",
    "compose_gain_kernel",
    "iq_finish_kernel",
    "iq_grid_kernel",
    "large_scale_kernel",
    "noise_sigma_kernel",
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


# ---- the large scale at pose nodes (apply_iq's per-block geometry) ---------------------------
PATTERN_ISOTROPIC, PATTERN_DIPOLE, PATTERN_TABLE = 0, 1, 2
NODE_COLUMNS = ("amp_db", "doppler_hz", "max_doppler_hz", "speed_mps", "turn_dps", "elevation_deg")
# Kernels whose results decide a sounder-period index (the floor of a time) use JIT_EXACT (see
# sounder/_jit.py): a block that ends exactly on a period boundary must not put its last grid
# point in the other period.
_RAD = math.pi / 180.0
_DEG = 180.0 / math.pi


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


@njit(**JIT)
def _mod360(x):
    return x % 360.0


@njit(**JIT)
def _pattern_db(kind, theta_grid, table, theta):
    if kind == PATTERN_ISOTROPIC:
        return 0.0
    if kind == PATTERN_DIPOLE:
        t = theta * _RAD
        s = math.sin(t)
        f = 0.0 if abs(s) < 1e-9 else math.cos(0.5 * math.pi * math.cos(t)) / s
        return 10.0 * math.log10(max(1.64 * f * f, 1e-4))
    return _interp(min(max(theta, 0.0), 180.0), theta_grid, table)


@njit(**JIT)
def _world_theta(dx, dy, dz, up):
    """Polar angle (deg) of a direction from a world-fixed vertical antenna axis."""
    z = dz / max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-12)
    if not up:
        z = -z
    return math.acos(min(max(z, -1.0), 1.0)) * _DEG


@njit(**JIT)
def _to_body(r, dx, dy, dz):
    """``R^T d`` for a body -> ENU rotation ``r`` (3 x 3)."""
    return (r[0, 0] * dx + r[1, 0] * dy + r[2, 0] * dz,
            r[0, 1] * dx + r[1, 1] * dy + r[2, 1] * dz,
            r[0, 2] * dx + r[1, 2] * dy + r[2, 2] * dz)


@njit(**JIT)
def _body_theta(r, dx, dy, dz, down):
    bx, by, bz = _to_body(r, dx, dy, dz)
    norm = math.sqrt(bx * bx + by * by + bz * bz)
    if norm == 0.0:
        norm = 1.0
    z = bz if down else -bz
    return math.acos(min(max(z / norm, -1.0), 1.0)) * _DEG


@njit(**JIT)
def large_scale_kernel(tt, t0, t1, start, end, tx, tx_vel, lam, amp_offset_db, free_space, fs_exponent, exc_d, exc_db,
                       theta_grid, tx_kind, tx_table, tx_up, rx_kind, rx_table, rx_up, attitude,
                       ground, ground_up_m, eps_re, eps_im, vertical, roughness_m,
                       af_elev, af_gain, az_nodes, az_low, az_high, blend_lo, blend_hi,
                       shadow_sigma, wave_vectors, shadow_phases, shadow_scale, min_doppler_hz, prev_t, prev_yaw, out):
    """Large-scale gain and motion at pose times ``tt``, the poses interpolated from a block's ends.

    Parameters
    ----------
    tt : float64[:]
        Pose times.
    t0, t1 : float
        The block's start and end times; ``start``, ``end`` (float64[9]) their poses in
        ``PoseTrack.FIELDS`` order. Inside ``[t0, t1]`` the poses are interpolated linearly
        (yaw the short way round); outside, the attitude and velocity are held and the position
        dead-reckoned with the nearest end's velocity.
    tx, tx_vel : float64[3]
        The transmitter's ENU position and velocity.
    lam : float
        Wavelength (m). ``amp_offset_db`` is added to every ``amp_db`` (transmit power and scale).
    free_space, fs_exponent, exc_d, exc_db
        Free-space loss on/off, its exponent, and the excess-loss table (empty: none).
    theta_grid, tx_kind, tx_table, tx_up, rx_kind, rx_table, rx_up, attitude
        The antenna patterns (``PATTERN_*`` kinds; table values on ``theta_grid``), their axes
        (up or down: the TX in the world frame, the RX in the body frame when ``attitude``).
    ground, ground_up_m, eps_re, eps_im, vertical, roughness_m
        The two-ray ground: on/off, its height, the complex relative permittivity, the
        polarisation and the rms roughness.
    af_elev, af_gain, az_nodes, az_low, az_high, blend_lo, blend_hi
        The airframe tables: gain against elevation (empty: none) and against body azimuth,
        closed over 360 degrees (empty: none), blended from low to high elevation.
    shadow_sigma, wave_vectors, shadow_phases, shadow_scale
        The shadowing field (``sigma = 0``: none).
    min_doppler_hz : float
        Floor added to the maximum Doppler.
    prev_t, prev_yaw : float
        The time and yaw of the previous evaluation (NaN: none), for the first turn rate.
    out : float64[:, 7]
        Rows ``NODE_COLUMNS`` plus the interpolated yaw (unwrapped from the start pose):
        ``amp_db, doppler_hz, max_doppler_hz, speed_mps, turn_dps, elevation_deg, yaw_deg``.
    """
    span = t1 - t0
    dyaw = (end[5] - start[5] + 180.0) % 360.0 - 180.0
    use_rot = attitude or az_nodes.size > 0
    r = np.empty((3, 3))
    fs_ref = 20.0 * math.log10(4.0 * math.pi / lam)
    k_wave = 2.0 * math.pi / lam
    eps = complex(eps_re, eps_im)
    pose = np.empty(9)
    for n in range(tt.size):
        t = tt[n]
        w = min(max((t - t0) / span, 0.0), 1.0) if span > 0 else 0.0
        for f in range(9):
            d = dyaw if f == 5 else end[f] - start[f]
            pose[f] = start[f] + w * d
        for f in range(3):
            if t < t0:
                pose[f] += (t - t0) * start[6 + f]
            if t > t1:
                pose[f] += (t - t1) * end[6 + f]
        rxe, rxn, rxu = pose[0], pose[1], pose[2]
        dx, dy, dz = rxe - tx[0], rxn - tx[1], rxu - tx[2]  # leaves the TX towards the RX
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        horiz = math.hypot(dx, dy)
        elev = math.atan2(dz, horiz) * _DEG
        fs = 0.0
        if free_space:
            fs = -(fs_ref + 10.0 * fs_exponent * math.log10(max(dist, lam)))
        if exc_d.size > 0:
            fs -= _interp(dist, exc_d, exc_db)
        if use_rot:
            rr, pp, yy = pose[3] * _RAD, pose[4] * _RAD, pose[5] * _RAD
            cr, sr, cp, sp, cy, sy = math.cos(rr), math.sin(rr), math.cos(pp), math.sin(pp), math.cos(yy), math.sin(yy)
            # body (forward, right, down) -> NED, then NED -> ENU (rows n, e, -d -> e, n, u)
            r[1, 0] = cy * cp
            r[1, 1] = cy * sp * sr - sy * cr
            r[1, 2] = cy * sp * cr + sy * sr
            r[0, 0] = sy * cp
            r[0, 1] = sy * sp * sr + cy * cr
            r[0, 2] = sy * sp * cr - cy * sr
            r[2, 0] = sp
            r[2, 1] = -(cp * sr)
            r[2, 2] = -(cp * cr)
        g_tx = _pattern_db(tx_kind, theta_grid, tx_table, _world_theta(dx, dy, dz, tx_up))
        if attitude:
            th_rx = _body_theta(r, -dx, -dy, -dz, not rx_up)
        else:
            th_rx = _world_theta(-dx, -dy, -dz, rx_up)
        g_rx = _pattern_db(rx_kind, theta_grid, rx_table, th_rx)
        gnd = 0.0
        if ground:
            h_tx = max(tx[2] - ground_up_m, 0.01)
            h_rx = max(rxu - ground_up_m, 0.01)
            hz = math.hypot(rxe - tx[0], rxn - tx[1])
            d1 = math.sqrt(hz * hz + (h_rx - h_tx) * (h_rx - h_tx))
            d2 = math.sqrt(hz * hz + (h_rx + h_tx) * (h_rx + h_tx))
            psi = math.atan2(h_rx + h_tx, hz)
            img_u = ground_up_m - h_rx
            g_tx2 = _pattern_db(tx_kind, theta_grid, tx_table, _world_theta(dx, dy, img_u - tx[2], tx_up))
            itx_u = ground_up_m - (tx[2] - ground_up_m)
            ex, ey, ez = tx[0] - rxe, tx[1] - rxn, itx_u - rxu
            if attitude:
                th2 = _body_theta(r, ex, ey, ez, not rx_up)
            else:
                th2 = _world_theta(ex, ey, ez, rx_up)
            g_rx2 = _pattern_db(rx_kind, theta_grid, rx_table, th2)
            s, c = math.sin(psi), math.cos(psi)
            root = cmath.sqrt(eps - c * c)
            if vertical:
                gamma = (eps * s - root) / (eps * s + root)
            else:
                gamma = (s - root) / (s + root)
            gr = 4.0 * math.pi * roughness_m * s / lam
            gamma = gamma * math.exp(-0.5 * gr * gr)
            ph = -k_wave * (d2 - d1)
            ratio = (10.0 ** ((g_tx2 + g_rx2 - g_tx - g_rx) / 20.0) * (d1 / d2)) * gamma * complex(math.cos(ph), math.sin(ph))
            gnd = 20.0 * math.log10(max(abs(1.0 + ratio), 1e-6))
        air = 0.0
        if af_elev.size > 0:
            air = _interp(elev, af_elev, af_gain)
        if az_nodes.size > 0:
            bx, by, _ = _to_body(r, -dx, -dy, -dz)
            phi = _mod360(math.atan2(by, bx) * _DEG)
            if phi < az_nodes[0]:
                phi += 360.0
            low = _interp(phi, az_nodes, az_low)
            high = _interp(phi, az_nodes, az_high)
            wb = min(max((elev - blend_lo) / (blend_hi - blend_lo), 0.0), 1.0)
            air += (1.0 - wb) * low + wb * high
        shadow = 0.0
        if shadow_sigma != 0.0:
            acc = 0.0
            for k in range(wave_vectors.shape[0]):
                acc += math.cos(rxe * wave_vectors[k, 0] + rxn * wave_vectors[k, 1] + rxu * wave_vectors[k, 2]
                                + shadow_phases[k])
            shadow = shadow_scale * acc
        vx, vy, vz = pose[6] - tx_vel[0], pose[7] - tx_vel[1], pose[8] - tx_vel[2]
        inv = 1.0 / max(dist, 1e-9)
        out[n, 0] = amp_offset_db + fs + g_tx + g_rx + gnd + air + shadow
        out[n, 1] = -((vx * dx + vy * dy + vz * dz) * inv) / lam
        out[n, 2] = math.sqrt(vx * vx + vy * vy + vz * vz) / lam + min_doppler_hz
        out[n, 3] = math.hypot(pose[6], pose[7])
        out[n, 5] = elev
        out[n, 6] = pose[5]
        if n == 0:
            pt, py = (t, pose[5]) if math.isnan(prev_t) else (prev_t, prev_yaw)
        else:
            pt, py = tt[n - 1], out[n - 1, 6]
        dtt = t - pt
        out[n, 4] = (((pose[5] - py) + 180.0) % 360.0 - 180.0) / dtt if dtt > 0 else 0.0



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
                c0 = fm * t0 if math.isnan(fad0) else fad0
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
                     phases, los_amp, diffuse_amp, out_re, out_im, out_dropped):
    """Apply the dropouts and the loss of lock to ``amp`` (dB, in place), then compose the complex gain.

    ``dropped_c[j]`` holds from sample ``j drop_step`` (empty: no dropouts; the last one holds to
    the end); ``loss_per`` is the loss of lock of each distinct period of ``per`` in order (empty:
    none). The rest are :func:`compose_gain_kernel`'s arguments; ``out_dropped`` gets the dropout
    state of each fine point.
    """
    nd = dropped_c.size
    j = 0
    for i in range(amp.size):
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
    compose_gain_kernel(amp, los, idx, f_idx, f_cycles, cos_angles, phases, los_amp, diffuse_amp, out_re, out_im)



@njit(**JIT_EXACT)
def noise_sigma_kernel(counter0, grid_step, fs_hz, period_s, jitter_db, noise_db, out):
    """Noise standard deviation per real component of each grid segment of a block.

    Segment ``s`` starts at stream sample ``counter0 + s grid_step`` (float); its level is
    ``noise_db`` plus the jitter of the sounder period holding that sample,
    ``jitter_db[period % jitter_db.size]`` (empty table: no jitter), as a variance per complex
    sample: ``sigma = sqrt(10^(level / 10) / 2)``.
    """
    m = jitter_db.size
    for s in range(out.size):
        level = noise_db
        if m > 0:
            t = (counter0 + s * grid_step) / fs_hz
            level = noise_db + jitter_db[np.int64(math.floor(t / period_s)) % m]
        out[s] = math.sqrt(10.0 ** (level / 10.0) / 2.0)
