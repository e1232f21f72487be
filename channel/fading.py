"""Rician small-scale fading with Doppler from the relative motion (sum of sinusoids).

The diffuse part is ``N`` scatterers with random arrival angles and phases (the realisation);
each one's phase advances with the Doppler ``v cos(alpha) / lambda`` of the current relative
speed, integrated over time, so speed changes do not make the phase jump. The specular part
carries the LOS Doppler, which the sounder's receiver tracks as a carrier offset.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RicianFading"]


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
            self._cycles = max_doppler_hz * t_s  # as if at this Doppler since t = 0
        elif t_s > self._t_last:
            self._cycles += max_doppler_hz * (t_s - self._t_last)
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
