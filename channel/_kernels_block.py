"""One numba call per ``Link.apply_iq`` block, no checks here: the gain grid generated from the
realisation (large scale at the block's nodes, the fine grid, dropouts, loss of lock, the complex
gain) and applied to the IQ (noise level per segment, then ``apply_channel_rot``).

It strings together the kernels of ``_kernels``, ``_kernels_scale`` and ``_kernels_state``, each
checked against its plain-numpy reference, so the only thing new here is the order, which is
``Link``'s numpy path's (``use_kernels = False``): ``tests/test_channel_link.py`` and
``tests/test_channel_kernels_block.py`` check the two give the same gains and IQ. Every constant
of the realisation comes packed (``pack(BLOCK_SCALARS, BLOCK_FLAGS, BLOCK_TABLES)``, built once),
and the streaming state in ``STATE``, because numba's dispatcher pays for every argument of
every call; what is left per block in Python is a few microseconds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sounder._jit import JIT_EXACT

from ._kernels import (apply_channel_rot, decorrelated_sigma_kernel, iq_finish_kernel, iq_grid_kernel,
                       noise_sigma_kernel)
from ._kernels_scale import large_scale_kernel, table
from ._kernels_state import dropout_kernel, tracking_kernel

__all__ = ["BLOCK_FLAGS", "BLOCK_SCALARS", "BLOCK_TABLES", "STATE", "STATUS", "iq_apply_block",
           "iq_gains_block", "origin_tolerance_s"]

BLOCK_SCALARS = ("period_s", "fs_hz", "los_amp", "diffuse_amp", "depth_db", "noise_db", "dmu", "dphase", "clip",
                 "ref_power_db", "track_level_db", "track_width_db", "track_hold_s", "track_depth_db",
                 "drop_rate_hz", "drop_per_mps", "drop_per_dps", "drop_max_rate_hz")
BLOCK_FLAGS = ("grid_step", "fading_step", "drop_step", "coarse_step", "fading", "dropout", "track", "noise",
               "decorrelate")
BLOCK_TABLES = ("rot_re", "rot_im", "cos_angles", "phases", "jitter_db", "ov_elev", "ov_unlock")
# counter: samples since the link's first block; origin_s: the stream time of counter 0 (NaN: not
# placed yet, set at the first block as t0 - counter / fs), so the noise jitter follows stream time
STATE = ("delay", "phase", "los_cycles", "fading_cycles", "turn_t", "turn_yaw", "turn_dps",
         "counter", "origin_s")
STATUS = ("ok", "dropout candidates not drawn", "tracking draws missing")

(_PERIOD, _FS, _LOS_AMP, _DIFF_AMP, _DEPTH, _NOISE_DB, _DMU, _DPHASE, _CLIP, _REF, _TR_LEVEL, _TR_WIDTH, _TR_HOLD,
 _TR_DEPTH, _DR_RATE, _DR_MPS, _DR_DPS, _DR_MAX) = range(18)
_GRID, _FADING_STEP, _DROP_STEP, _COARSE, _HAS_FADING, _HAS_DROPOUT, _HAS_TRACK, _HAS_NOISE, _DECORRELATE = range(9)
_T_ROT_RE, _T_ROT_IM, _T_COS, _T_PH, _T_JITTER, _T_OV_ELEV, _T_OV_UNLOCK = range(7)
_S_LOS, _S_FADING, _S_TURN_T, _S_TURN_YAW, _S_TURN_DPS, _S_COUNTER, _S_ORIGIN = 2, 3, 4, 5, 6, 7, 8
_NF = len(BLOCK_FLAGS)


@njit(**JIT_EXACT)
def _block_gains(n, t0, t1, poses, ls_rf, ls_ri, nodes, bf, bi, st, cand, drop_st, track_u, track_st):
    """The block's complex gain grid: ``(status, re, im, f_los, dropped, spread)``; ``nodes`` rows
    ``(t, NODE_COLUMNS...)`` (grid mode) or empty (exact mode: evaluated here, at the block's start,
    end and every ``coarse_step`` samples)."""
    grid_step, fading_step, drop_step = bi[_GRID], bi[_FADING_STEP], bi[_DROP_STEP]
    k = -(-n // grid_step) + 1
    turn_t, turn_yaw, turn_dps = st[_S_TURN_T], st[_S_TURN_YAW], st[_S_TURN_DPS]
    if nodes.shape[0] == 0:
        coarse = bi[_COARSE]
        nn = -(-n // coarse) + 1
        tt = np.empty(nn)
        for i in range(nn):
            tt[i] = t0 + (float(min(i * coarse, n)) / n) * (t1 - t0)
        rows = np.empty((nn, 7))
        large_scale_kernel(tt, t0, t1, poses[0], poses[1], ls_rf, ls_ri, turn_t, turn_yaw, turn_dps, rows)
        turn_t, turn_yaw, turn_dps = tt[nn - 1], rows[nn - 1, 6], rows[nn - 1, 4]
        node_t = tt
        cols = rows[:, :6]
    else:
        node_t = nodes[:, 0]
        cols = nodes[:, 1:]
    # contiguous node columns for the interpolations
    node = np.empty((6, node_t.size))
    for c in range(6):
        for i in range(node_t.size):
            node[c, i] = cols[i, c]
    m = -(-n // fading_step) + 1 if bi[_HAS_FADING] != 0 else 0
    nd = -(-n // drop_step) if bi[_HAS_DROPOUT] != 0 else 0
    idx, t_fine, amp, f_los, los, first_elev = (np.empty(k), np.empty(k), np.empty(k), np.empty(k), np.empty(k),
                                                np.empty(k))
    f_idx, f_cycles = np.empty(m), np.empty(m)
    d_t, d_speed, d_turn = np.empty(nd), np.empty(nd), np.empty(nd)
    per, first = np.empty(k, dtype=np.int64), np.empty(k, dtype=np.int64)
    n_per = iq_grid_kernel(n, t0, t1, grid_step, fading_step, drop_step, bf[_PERIOD], bf[_FS], node_t, node[0],
                           node[1], node[2], node[3], node[4], node[5], st[_S_LOS], st[_S_FADING], idx, t_fine, amp,
                           f_los, los, f_idx, f_cycles, d_t, d_speed, d_turn, per, first, first_elev)
    dropped_c = np.zeros(nd, dtype=np.bool_)
    re, im, spread = np.empty(k), np.empty(k), np.zeros(k)
    dropped = np.zeros(k, dtype=np.bool_)
    if nd > 0 and not dropout_kernel(d_t, d_speed, d_turn, cand, drop_st, bf[_DR_RATE], bf[_DR_MPS], bf[_DR_DPS],
                                     bf[_DR_MAX], dropped_c):
        return 1, re, im, f_los, dropped, spread
    loss = np.empty(0)
    if bi[_HAS_TRACK] != 0:
        kp = np.empty(n_per, dtype=np.int64)
        level = np.empty(n_per)
        for q in range(n_per):
            f = first[q]
            kp[q] = per[f]
            level[q] = bf[_REF] + amp[f]
            if nd > 0 and dropped_c[min(f * grid_step // drop_step, nd - 1)]:
                level[q] = bf[_REF] + (amp[f] - bf[_DEPTH])
            j = kp[q] - int(track_st[3])  # the column of its draws (read only for a new period)
            if (math.isnan(track_st[1]) or kp[q] > track_st[1]) and (j < -track_u.shape[1] or j >= track_u.shape[1]):
                return 2, re, im, f_los, dropped, spread
        loss = np.empty(n_per)
        tracking_kernel(kp, level, first_elev[:n_per], True, track_u, bf[_TR_LEVEL], bf[_TR_WIDTH], bf[_TR_HOLD],
                        bf[_TR_DEPTH], bf[_PERIOD], table(bf, bi, _NF, _T_OV_ELEV), table(bf, bi, _NF, _T_OV_UNLOCK),
                        track_st, loss)
    iq_finish_kernel(amp, idx, dropped_c, drop_step, bf[_DEPTH], per, loss, los, f_idx, f_cycles,
                     table(bf, bi, _NF, _T_COS), table(bf, bi, _NF, _T_PH), bf[_LOS_AMP], bf[_DIFF_AMP], re, im,
                     dropped, bi[_DECORRELATE] != 0, spread)
    st[_S_LOS] = los[k - 1] % 1.0
    if m > 0:
        st[_S_FADING] = f_cycles[m - 1]
    st[_S_TURN_T], st[_S_TURN_YAW], st[_S_TURN_DPS] = turn_t, turn_yaw, turn_dps
    return 0, re, im, f_los, dropped, spread


@njit(**JIT_EXACT)
def iq_gains_block(n, t0, t1, poses, ls_rf, ls_ri, nodes, bf, bi, st, cand, drop_st, track_u, track_st):
    """``Link.iq_gains`` in one call: ``(status, re, im, doppler_hz, dropped)`` (``STATUS``).

    Parameters
    ----------
    n : int
        Block length (>= 1); ``t0``, ``t1`` its start and end times, ``poses`` (float64[2, 9]) the
        poses there in ``PoseTrack.FIELDS`` order.
    ls_rf, ls_ri
        The large scale, packed for ``large_scale_kernel``.
    nodes : float64[:, 7]
        Grid mode: the large-scale nodes ``(t, NODE_COLUMNS...)`` covering the block; exact mode:
        no rows.
    bf, bi
        The rest of the realisation, packed (``BLOCK_SCALARS``, ``BLOCK_FLAGS``, ``BLOCK_TABLES``).
    st : float64[11]
        The link's streaming state (``STATE``), updated in place.
    cand, drop_st
        The dropout process's drawn candidates and state (``_kernels_state.dropout_kernel``).
    track_u, track_st
        The loss-of-lock draws per period and its state (``_kernels_state.tracking_kernel``).
    """
    return _block_gains(n, t0, t1, poses, ls_rf, ls_ri, nodes, bf, bi, st, cand, drop_st, track_u, track_st)


@njit(**JIT_EXACT)
def origin_tolerance_s(t0_s, fs_hz):
    """How far a block's start may lie from where the samples so far end and still continue them:
    two samples, plus about seven float spacings of the time (2.4e-7 s each at UNIX time)."""
    return 2.0 / fs_hz + 1e-15 * abs(t0_s)


@njit(**JIT_EXACT)
def iq_apply_block(x, out, t0, t1, poses, ls_rf, ls_ri, nodes, bf, bi, st, cand, drop_st, track_u, track_st, seed,
                   ring):
    """``Link.apply_iq`` in one call: the gain grid of :func:`iq_gains_block`, the noise level of
    each segment (its jitter from the sounder period of the segment's stream time, ``origin_s +
    sample / fs``; ``origin_s`` placed at the first block), then ``apply_channel_rot`` from ``x``
    (complex64, length >= 1) into ``out``, with ``ring`` the link's history of input samples
    (the sample-clock delay's). Returns the status (``STATUS``; nonzero: nothing applied, the
    state untouched)."""
    n = x.size
    status, re, im, _, _, spread = _block_gains(n, t0, t1, poses, ls_rf, ls_ri, nodes, bf, bi, st, cand, drop_st,
                                                track_u, track_st)
    if status != 0:
        return status
    grid_step = bi[_GRID]
    n_seg = re.size - 1
    sigma = np.zeros(n_seg)
    counter = st[_S_COUNTER]
    # placed at the first block and after a gap in the stream time (Link._place_iq_origin);
    # 0.0 for a contiguous stream from t = 0: bit for bit as before
    if math.isnan(st[_S_ORIGIN]) or abs(t0 - (st[_S_ORIGIN] + counter / bf[_FS])) > origin_tolerance_s(t0, bf[_FS]):
        st[_S_ORIGIN] = t0 - counter / bf[_FS]
    if bi[_HAS_NOISE] != 0:
        noise_sigma_kernel(counter, grid_step, bf[_FS], bf[_PERIOD], table(bf, bi, _NF, _T_JITTER), bf[_NOISE_DB],
                           sigma, st[_S_ORIGIN])
    if bi[_DECORRELATE] != 0:
        decorrelated_sigma_kernel(x, grid_step, spread, sigma)
    apply_channel_rot(x, out, st[0:2], ring, re, im, grid_step, bf[_DMU], bf[_DPHASE], table(bf, bi, _NF, _T_ROT_RE),
                      table(bf, bi, _NF, _T_ROT_IM), sigma, seed, np.uint64(counter), bf[_CLIP], True)
    st[_S_COUNTER] = counter + n
    return 0
