"""Rician small-scale fading with Doppler from the relative motion (sum of sinusoids).

The diffuse part is ``N`` scatterers with random arrival angles and phases (the realisation);
each one's phase advances with the Doppler ``v cos(alpha) / lambda`` of the current relative
speed, integrated over time, so speed changes do not make the phase jump. The specular part
carries the LOS Doppler, which the sounder's receiver tracks as a carrier offset.
"""

from __future__ import annotations

import numpy as np

from .errors import ChannelError

__all__ = ["FAR_ORIGIN_S", "MAX_FADING_CYCLES", "RicianFading", "check_cycles", "start_cycles"]

# A stream whose first time lies this far from 0 (a clock set to UNIX or GPS time) starts its
# Doppler cycles, and its loss-of-lock draws, at that first time instead of at t = 0: counted
# from 0 the phases would pass the range of the vectorised sine (about 1.6e9 rad) and the
# draws would take hours and gigabytes. Nearer to 0 every seed's stream is as it always was.
FAR_ORIGIN_S = 32768.0
# Beyond this many cycles (2 pi times it is 1.3e9 rad, inside that range) a link refuses to go
# on instead of producing NaN: about 20 days of continuous running at 10 m/s.
MAX_FADING_CYCLES = 2.0e8


def check_cycles(cycles: float, where: str) -> None:
    """Raise ``ChannelError`` (naming *where*) once the Doppler cycles pass ``MAX_FADING_CYCLES``."""
    if abs(cycles) > MAX_FADING_CYCLES:
        raise ChannelError(f"{where}: the fading has run {cycles:.3g} Doppler cycles, beyond "
                           f"{MAX_FADING_CYCLES:.3g} (about 20 days at 10 m/s); start a new link")


def start_cycles(max_doppler_hz: float, t_s: float) -> float:
    """The Doppler cycles of a fading process first evaluated at ``t_s``: as if at this Doppler
    since t = 0, or 0 for a first time beyond ``FAR_ORIGIN_S``."""
    return max_doppler_hz * t_s if abs(t_s) < FAR_ORIGIN_S else 0.0


class RicianFading:
    """One realisation of a Rician fading process.

    Parameters
    ----------
    k_factor_db : float
        Ratio of specular to diffuse power.
    n_sinusoids : int
        Diffuse components.
    rng : numpy.random.Generator
        Source of the realisation.
    """

    def __init__(self, k_factor_db: float, n_sinusoids: int, rng: np.random.Generator):
        k = 10.0 ** (k_factor_db / 10.0)
        self.los_amplitude = float(np.sqrt(k / (k + 1.0)))
        self.diffuse_amplitude = float(np.sqrt(1.0 / ((k + 1.0) * n_sinusoids)))
        self.cos_angles = np.cos(rng.uniform(0.0, 2.0 * np.pi, n_sinusoids))
        self.phases = rng.uniform(0.0, 2.0 * np.pi, n_sinusoids)
        # integrated Doppler "distance" (metres of relative travel / wavelength), kept across calls
        self._cycles = 0.0
        self._t_last: float | None = None

    def advance(self, t_s: float, max_doppler_hz: float) -> float:
        """Move the process to ``t_s`` at the current maximum Doppler; returns the cycles at ``t_s``."""
        if self._t_last is None:
            self._cycles = start_cycles(max_doppler_hz, t_s)
        elif t_s > self._t_last:
            self._cycles += max_doppler_hz * (t_s - self._t_last)
            check_cycles(self._cycles, "RicianFading")
        self._t_last = t_s if self._t_last is None else max(self._t_last, t_s)
        return self._cycles

    def gains(self, cycles) -> np.ndarray:
        """Complex diffuse-plus-specular gain at integrated Doppler cycles (specular phase 0)."""
        c = np.asarray(cycles, dtype=np.float64)
        arg = 2.0 * np.pi * c[..., None] * self.cos_angles + self.phases
        diffuse = self.diffuse_amplitude * (np.cos(arg).sum(axis=-1) + 1j * np.sin(arg).sum(axis=-1))
        return self.los_amplitude + diffuse

    def power_over(self, cycles_start: float, cycles_end: float, n: int = 32) -> float:
        """Mean ``|h|^2`` over an interval (what a non-coherent period average sees)."""
        h = self.gains(np.linspace(cycles_start, cycles_end, n))
        return float(np.mean(np.abs(h) ** 2))
