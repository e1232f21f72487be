"""numba kernels of the channel's two state machines, no checks here: the receiver dropouts
(``dropout_kernel``, wrapped by :class:`channel.dropout.DropoutProcess`) and the receiver's loss
of lock (``tracking_kernel``, wrapped by :meth:`channel.link.Link.tracking_loss_db`).

Both take random numbers drawn beforehand from the realisation's generator, in the order the
process consumes them, so a seed gives the same states however the times are split into calls
(and the same as drawing each number when it is needed). Both decide by comparing floats, so
they are compiled without fastmath (``JIT_EXACT``) and round like Python. Plain-Python
references: ``tests/test_channel_kernels_state.py``.
"""

from __future__ import annotations

import math

from numba import njit

from sounder._jit import JIT_EXACT

from ._kernels import _interp

__all__ = ["DROP_STATE", "TRACK_STATE", "dropout_kernel", "tracking_kernel"]

DROP_STATE = ("next_index", "n_complete", "until_s", "pending_start_s")
TRACK_STATE = ("tracking", "last_period", "loss_db", "first_draw_period")
# last_period NaN: no period seen yet; first_draw_period: the period whose draws are column 0 of u

MAX_SPEED_MPS = 25.0
MAX_TURN_DPS = 90.0


@njit(**JIT_EXACT)
def dropout_kernel(t, speed, turn, cand, state, rate_hz, rate_per_mps, rate_per_dps, max_rate_hz, out):
    """Dropout states at increasing times ``t`` (with the horizontal speed and the yaw rate there).

    Parameters
    ----------
    cand : float64[3, :]
        The candidate starts (a Poisson process at ``max_rate_hz``) with their acceptance
        uniform and their duration, complete up to ``state[1]``.
    state : float64[4]
        ``DROP_STATE``: the next candidate, how many are complete, the end of the current
        dropout and the start of the first incomplete candidate; updated in place.
    out : bool[:]
        Whether each time is in a dropout.

    Returns
    -------
    ok : bool
        False if a time reached a candidate that is not drawn yet (the caller draws first).

    Notes
    -----
    A candidate becomes a dropout with probability ``rate(t) / max_rate`` (thinning), the rate
    taken at the first time at or after its start: ``min(rate_hz + rate_per_mps min(|v|, 25) +
    rate_per_dps min(|w|, 90), max_rate_hz)``.
    """
    j = int(state[0])
    nc = int(state[1])
    until = state[2]
    pending = state[3]
    ok = True
    for i in range(t.size):
        ti = t[i]
        if j == nc and pending <= ti:
            ok = False
            break
        if j < nc and cand[0, j] <= ti:
            p = min(rate_hz + rate_per_mps * min(abs(speed[i]), MAX_SPEED_MPS)
                    + rate_per_dps * min(abs(turn[i]), MAX_TURN_DPS), max_rate_hz) / max_rate_hz
            while j < nc and cand[0, j] <= ti:
                if cand[1, j] < p:
                    until = max(until, cand[0, j] + cand[2, j])
                j += 1
            if j == nc and pending <= ti:
                ok = False
                break
        out[i] = ti < until
    state[0] = j
    state[2] = until
    return ok


@njit(**JIT_EXACT)
def tracking_kernel(period, signal_db, elevation_deg, use_elevation, u, level_db, width_db, hold_s, depth_db,
                    period_s, ov_elev, ov_unlock, state, out):
    """Loss of the correlation peak (dB, 0 while tracking) of sounder periods ``period`` (not decreasing).

    Parameters
    ----------
    period : int64[:]
        Period indices; a period seen before keeps its state (its first visit decides).
    signal_db, elevation_deg : float64[:]
        The level and the elevation of each entry (``use_elevation`` False: no elevation).
    u : float64[3, :]
        Per period: the redraw uniform, the state uniform, the loss uniform; column ``j`` holds
        period ``state[3] + j``.
    level_db, width_db, hold_s, depth_db, period_s : float
        ``P(track) = 1 / (1 + exp(-(signal - level) / width))`` (``level <= -200``: 1), redrawn
        with probability ``dt / hold_s`` per new period (``hold_s <= 0``: always); off lock the
        loss is ``depth_db`` times the loss uniform.
    ov_elev, ov_unlock : float64[:]
        ``P(track)`` is multiplied by ``1 - interp(elevation, ov_elev, ov_unlock)`` (0 below the
        table; empty: none).
    state : float64[4]
        ``TRACK_STATE``, updated in place (``state[3]`` is only read).
    out : float64[:]
    """
    tracking = state[0] != 0.0
    last = state[1]
    loss = state[2]
    base = int(state[3])
    for i in range(period.size):
        k = period[i]
        if math.isnan(last) or k > last:
            steps = 1 if math.isnan(last) else k - int(last)
            j = k - base
            if hold_s <= 0.0 or u[0, j] < (steps * period_s) / hold_s:
                p = 1.0
                if level_db > -200.0:
                    p = 1.0 / (1.0 + math.exp(-(signal_db[i] - level_db) / width_db))
                if ov_unlock.size > 0 and use_elevation:
                    e = elevation_deg[i]
                    p = p * (1.0 - (0.0 if e < ov_elev[0] else _interp(e, ov_elev, ov_unlock)))
                tracking = u[1, j] < p
            loss = 0.0 if tracking else depth_db * u[2, j]
            last = float(k)
        out[i] = loss
    state[0] = 1.0 if tracking else 0.0
    state[1] = last
    state[2] = loss
