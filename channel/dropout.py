"""Receiver dropouts: an on/off process whose start rate grows with speed and turn rate.

Candidate starts form a Poisson process at the highest rate, drawn in time order from the
realisation's generator; a candidate becomes a dropout with probability ``rate(t) / max_rate``
(thinning), so the process is exact for a rate that is constant between calls and a seed
reproduces it for the same sequence of calls.

The candidates are drawn ahead of the times asked for (the first gap, then per candidate its
acceptance uniform, its duration and the gap to the next), in the order a lazy process would
draw them, so drawing ahead changes no value; the state machine itself is a numba kernel
(``_kernels_state.dropout_kernel``) that ``Link.apply_iq`` also runs inside its block kernel.
"""

from __future__ import annotations

import numpy as np

from . import _kernels_state as _kstate
from .errors import ChannelError

__all__ = ["DropoutProcess"]

DRAW_CHUNK = 32  # candidates drawn at a time once the process needs more


class DropoutProcess:
    """Stateful dropout process evaluated at increasing times.

    Parameters
    ----------
    rate_hz, rate_per_mps, rate_per_dps : float
        Start rate at rest and its growth with horizontal speed (m/s) and yaw rate (deg/s).
    mean_duration_s : float
        Mean of the exponential dropout duration.
    rng : numpy.random.Generator
        The realisation's generator (consumed in time order, ahead of need).
    """

    MAX_SPEED_MPS = _kstate.MAX_SPEED_MPS
    MAX_TURN_DPS = _kstate.MAX_TURN_DPS

    def __init__(self, rate_hz: float, rate_per_mps: float, rate_per_dps: float, mean_duration_s: float,
                 rng: np.random.Generator):
        self.rate_hz, self.rate_per_mps, self.rate_per_dps = rate_hz, rate_per_mps, rate_per_dps
        self.mean_duration_s = mean_duration_s
        self.max_rate_hz = rate_hz + rate_per_mps * self.MAX_SPEED_MPS + rate_per_dps * self.MAX_TURN_DPS
        self._rng = rng
        self._started = False
        # candidates (start_s, accept_u, duration_s), complete up to state[1]; see _kernels_state.DROP_STATE
        self.candidates = np.empty((3, 0))
        self.state = np.array([0.0, 0.0, -np.inf, np.inf])

    def rate(self, speed_mps: float, turn_dps: float) -> float:
        """Start rate (1/s) at a horizontal speed and a yaw rate."""
        return min(self.rate_hz + self.rate_per_mps * min(abs(speed_mps), self.MAX_SPEED_MPS)
                   + self.rate_per_dps * min(abs(turn_dps), self.MAX_TURN_DPS), self.max_rate_hz)

    def ensure(self, t_first_s: float, t_last_s: float) -> None:
        """Draw candidates until every one starting at or before ``t_last_s`` is complete.

        ``t_first_s`` is the first time the process will be asked about (it places the first
        candidate, as a lazy process would at its first call).
        """
        if self.max_rate_hz <= 0.0 or (self._started and t_last_s < self.state[3]):
            return
        rng, gap = self._rng, 1.0 / self.max_rate_hz
        if not self._started:
            self.state[3] = t_first_s + rng.exponential(gap)
            self._started = True
        new = []
        pending = float(self.state[3])
        while pending <= t_last_s or len(new) < DRAW_CHUNK:
            # the order of a lazy process: acceptance, duration, then the next candidate's gap
            accept_u = rng.uniform()
            duration = rng.exponential(self.mean_duration_s)
            new.append((pending, accept_u, duration))
            pending = pending + rng.exponential(gap)
        j, nc = int(self.state[0]), int(self.state[1])
        self.candidates = np.concatenate([self.candidates[:, j:nc], np.array(new).T], axis=1)
        self.state[:2] = (0.0, float(self.candidates.shape[1]))
        self.state[3] = pending

    def dropped_many(self, t_s, speed_mps=0.0, turn_dps=0.0) -> np.ndarray:
        """Dropout states at increasing times ``t_s`` (times must not decrease across calls)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        out = np.zeros(t.size, dtype=np.bool_)
        if self.max_rate_hz <= 0.0 or t.size == 0:
            return out
        speed = np.broadcast_to(np.asarray(speed_mps, dtype=np.float64), t.shape)
        turn = np.broadcast_to(np.asarray(turn_dps, dtype=np.float64), t.shape)
        self.ensure(float(t[0]), float(t.max()))
        if not self.kernel(t, speed, turn, out):
            raise ChannelError("DropoutProcess: a candidate was not drawn ahead")  # never: ensure covers t
        return out

    def kernel(self, t, speed, turn, out) -> bool:
        """Run the state machine (candidates must already be drawn, :meth:`ensure`)."""
        return _kstate.dropout_kernel(t, np.ascontiguousarray(speed), np.ascontiguousarray(turn), self.candidates,
                                      self.state, self.rate_hz, self.rate_per_mps, self.rate_per_dps,
                                      self.max_rate_hz, out)

    def dropped(self, t_s: float, speed_mps: float = 0.0, turn_dps: float = 0.0) -> bool:
        """Whether the receiver is in a dropout at ``t_s`` (times must not decrease)."""
        if self.max_rate_hz <= 0.0:
            return False
        return bool(self.dropped_many(t_s, speed_mps, turn_dps)[0])
