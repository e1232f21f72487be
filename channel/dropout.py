"""Receiver dropouts: an on/off process whose start rate grows with speed and turn rate.

Candidate starts form a Poisson process at the highest rate, drawn in time order from the
realisation's generator; a candidate becomes a dropout with probability ``rate(t) / max_rate``
(thinning), so the process is exact for a rate that is constant between calls and a seed
reproduces it for the same sequence of calls.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DropoutProcess"]


class DropoutProcess:
    """Stateful dropout process evaluated at increasing times.

    Parameters
    ----------
    rate_hz, rate_per_mps, rate_per_dps : float
        Start rate at rest and its growth with horizontal speed (m/s) and yaw rate (deg/s).
    mean_duration_s : float
        Mean of the exponential dropout duration.
    rng : numpy.random.Generator
        The realisation's generator (consumed lazily, in time order).
    """

    MAX_SPEED_MPS = 25.0
    MAX_TURN_DPS = 90.0

    def __init__(self, rate_hz: float, rate_per_mps: float, rate_per_dps: float, mean_duration_s: float,
                 rng: np.random.Generator):
        self.rate_hz, self.rate_per_mps, self.rate_per_dps = rate_hz, rate_per_mps, rate_per_dps
        self.mean_duration_s = mean_duration_s
        self.max_rate_hz = rate_hz + rate_per_mps * self.MAX_SPEED_MPS + rate_per_dps * self.MAX_TURN_DPS
        self._rng = rng
        self._next_candidate: float | None = None
        self._until = -np.inf
        self._t = None

    def rate(self, speed_mps: float, turn_dps: float) -> float:
        """Start rate (1/s) at a horizontal speed and a yaw rate."""
        return min(self.rate_hz + self.rate_per_mps * min(abs(speed_mps), self.MAX_SPEED_MPS)
                   + self.rate_per_dps * min(abs(turn_dps), self.MAX_TURN_DPS), self.max_rate_hz)

    def dropped(self, t_s: float, speed_mps: float = 0.0, turn_dps: float = 0.0) -> bool:
        """Whether the receiver is in a dropout at ``t_s`` (times must not decrease)."""
        if self.max_rate_hz <= 0.0:
            return False
        if self._next_candidate is None:
            self._next_candidate = t_s + self._rng.exponential(1.0 / self.max_rate_hz)
        elif t_s < self._next_candidate:  # no candidate to draw: the rate is not needed
            return t_s < self._until
        p_accept = self.rate(speed_mps, turn_dps) / self.max_rate_hz
        while self._next_candidate <= t_s:
            start = self._next_candidate
            # both draws happen for every candidate, so how often this is called does not change them
            accept = self._rng.uniform() < p_accept
            duration = self._rng.exponential(self.mean_duration_s)
            if accept:
                self._until = max(self._until, start + duration)
            self._next_candidate = start + self._rng.exponential(1.0 / self.max_rate_hz)
        return t_s < self._until
