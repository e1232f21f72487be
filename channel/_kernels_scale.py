"""numba kernel of the large scale at pose nodes (apply_iq's per-block geometry), no checks here.

``large_scale_kernel`` evaluates geometry, antenna patterns with attitude, the two-ray ground,
the airframe, the shadowing field, the Doppler and the turn rate at pose times interpolated
from a block's ends. Its parameters, the realisation's constants, come packed in one float64
and one int64 array (``pack``; layout below), built once per link, because numba's dispatcher
pays for every argument of every call. Its plain-numpy reference is ``Link``'s own numpy path
(``use_kernels = False``; ``tests/test_channel_kernels.py``).
"""

from __future__ import annotations

import cmath
import math

import numpy as np
from numba import njit

from sounder._jit import JIT

from ._kernels import _interp
from ._kernels_trig import cos as _cos

__all__ = [
    "NODE_COLUMNS",
    "PATTERN_DIPOLE",
    "PATTERN_ISOTROPIC",
    "PATTERN_TABLE",
    "SCALE_FLAGS",
    "SCALE_SCALARS",
    "SCALE_TABLES",
    "large_scale_kernel",
    "pack",
    "table",
]

PATTERN_ISOTROPIC, PATTERN_DIPOLE, PATTERN_TABLE = 0, 1, 2
NODE_COLUMNS = ("amp_db", "doppler_hz", "max_doppler_hz", "speed_mps", "turn_dps", "elevation_deg")
_RAD = math.pi / 180.0
_DEG = 180.0 / math.pi

# the packed layout: rf = [scalars..., tables...], ri = [flags..., table offsets (n_tables + 1)]
SCALE_SCALARS = ("lam", "amp_offset_db", "fs_exponent", "ground_up_m", "eps_re", "eps_im", "roughness_m",
                 "blend_lo", "blend_hi", "shadow_sigma", "shadow_scale", "min_doppler_hz",
                 "tx_e", "tx_n", "tx_u", "tx_ve", "tx_vn", "tx_vu")
SCALE_FLAGS = ("free_space", "tx_kind", "tx_up", "rx_kind", "rx_up", "attitude", "ground", "vertical")
SCALE_TABLES = ("exc_d", "exc_db", "theta_grid", "tx_table", "rx_table", "af_elev", "af_gain", "az_nodes",
                "az_low", "az_high", "wave_vectors", "shadow_phases")
(_LAM, _AMP_OFFSET, _FS_EXP, _GROUND_UP, _EPS_RE, _EPS_IM, _ROUGH, _BLEND_LO, _BLEND_HI, _SHADOW_SIGMA,
 _SHADOW_SCALE, _MIN_DOPPLER, _TX) = range(13)
_F_FREE, _F_TX_KIND, _F_TX_UP, _F_RX_KIND, _F_RX_UP, _F_ATT, _F_GROUND, _F_VERT = range(8)
(_T_EXC_D, _T_EXC_DB, _T_THETA, _T_TX, _T_RX, _T_AF_ELEV, _T_AF_GAIN, _T_AZ, _T_AZ_LOW, _T_AZ_HIGH, _T_WAVE,
 _T_PHASE) = range(12)


def pack(scalars, flags, tables) -> tuple[np.ndarray, np.ndarray]:
    """``(rf, ri)``: the float scalars then the tables, flattened (float64), and the int flags then
    the tables' offsets in ``rf`` (one more than there are tables: table ``t`` is
    ``rf[ri[F + t]:ri[F + t + 1]]``, ``F = len(flags)``)."""
    parts = [np.ascontiguousarray(t, dtype=np.float64).ravel() for t in tables]
    rf = np.concatenate([np.asarray(scalars, dtype=np.float64)] + parts)
    offsets = len(scalars) + np.concatenate([[0], np.cumsum([p.size for p in parts])])
    return rf, np.concatenate([np.asarray(flags, dtype=np.int64), offsets.astype(np.int64)])


@njit(**JIT)
def table(rf, ri, n_flags, t):
    """Table ``t`` of a packed ``(rf, ri)`` (a view)."""
    return rf[ri[n_flags + t]:ri[n_flags + t + 1]]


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
def large_scale_kernel(tt, t0, t1, start, end, rf, ri, prev_t, prev_yaw, prev_dps, out):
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
    rf, ri : float64[:], int64[:]
        The realisation (``pack(SCALE_SCALARS, SCALE_FLAGS, SCALE_TABLES)``): the transmitter's
        ENU position and velocity, the wavelength and ``amp_offset_db`` (added to every
        ``amp_db``); free space on/off, its exponent and the excess-loss table (empty: none);
        the antenna patterns (``PATTERN_*`` kinds, table values on ``theta_grid``) and their axes
        (the TX in the world frame, the RX in the body frame when ``attitude``); the two-ray
        ground (on/off, height, complex permittivity, polarisation, rms roughness); the airframe
        tables against elevation and against body azimuth (closed over 360 degrees; empty:
        none), blended from low to high elevation; the shadowing field (``sigma = 0``: none;
        ``wave_vectors`` flattened n x 3); the floor added to the maximum Doppler.
    prev_t, prev_yaw, prev_dps : float
        The time, yaw and turn rate of the previous evaluation (``prev_t`` NaN: none), for the
        first turn rate. A node at the time of the one before it (a block's first node is the
        previous block's last) keeps that node's rate: a zero time step says nothing of the yaw
        rate, and a 0 there would hide the turn from the block's first dropout check.
    out : float64[:, 7]
        Rows ``NODE_COLUMNS`` plus the interpolated yaw (unwrapped from the start pose):
        ``amp_db, doppler_hz, max_doppler_hz, speed_mps, turn_dps, elevation_deg, yaw_deg``.
    """
    nf = 8
    tx = rf[_TX:_TX + 3]
    tx_vel = rf[_TX + 3:_TX + 6]
    lam, amp_offset_db, fs_exponent = rf[_LAM], rf[_AMP_OFFSET], rf[_FS_EXP]
    ground_up_m, roughness_m = rf[_GROUND_UP], rf[_ROUGH]
    eps_re, eps_im = rf[_EPS_RE], rf[_EPS_IM]
    blend_lo, blend_hi = rf[_BLEND_LO], rf[_BLEND_HI]
    shadow_sigma, shadow_scale, min_doppler_hz = rf[_SHADOW_SIGMA], rf[_SHADOW_SCALE], rf[_MIN_DOPPLER]
    free_space, tx_kind, tx_up, rx_kind = ri[_F_FREE] != 0, ri[_F_TX_KIND], ri[_F_TX_UP] != 0, ri[_F_RX_KIND]
    rx_up, attitude, ground, vertical = ri[_F_RX_UP] != 0, ri[_F_ATT] != 0, ri[_F_GROUND] != 0, ri[_F_VERT] != 0
    exc_d, exc_db = table(rf, ri, nf, _T_EXC_D), table(rf, ri, nf, _T_EXC_DB)
    theta_grid, tx_table, rx_table = table(rf, ri, nf, _T_THETA), table(rf, ri, nf, _T_TX), table(rf, ri, nf, _T_RX)
    af_elev, af_gain = table(rf, ri, nf, _T_AF_ELEV), table(rf, ri, nf, _T_AF_GAIN)
    az_nodes, az_low, az_high = table(rf, ri, nf, _T_AZ), table(rf, ri, nf, _T_AZ_LOW), table(rf, ri, nf, _T_AZ_HIGH)
    wave_vectors, shadow_phases = table(rf, ri, nf, _T_WAVE), table(rf, ri, nf, _T_PHASE)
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
            ratio = ((10.0 ** ((g_tx2 + g_rx2 - g_tx - g_rx) / 20.0) * (d1 / d2)) * gamma
                     * complex(math.cos(ph), math.sin(ph)))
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
            for k in range(shadow_phases.size):  # vectorised: _kernels_trig.cos
                acc += _cos(rxe * wave_vectors[3 * k] + rxn * wave_vectors[3 * k + 1] + rxu * wave_vectors[3 * k + 2]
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
            pr = prev_dps
        else:
            pt, py, pr = tt[n - 1], out[n - 1, 6], out[n - 1, 4]
        dtt = t - pt
        out[n, 4] = (((pose[5] - py) + 180.0) % 360.0 - 180.0) / dtt if dtt > 0 else pr
