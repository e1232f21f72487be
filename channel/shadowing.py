"""Spatially correlated log-normal shadowing: a frozen random field over the field's space.

The field is a sum of random Fourier features whose wave vectors are drawn from the spectrum
of its covariance, so one realisation gives the same shadowing wherever and whenever a place
is revisited, with the right variance and correlation distance. Two covariances:

* ``gaussian``: ``sigma^2 exp(-r^2 / L^2)``, a smooth field (wave vectors normal with standard
  deviation ``sqrt(2) / L``): what the flights show, 5 dB between 1-s bins yet about 1 dB
  inside a second;
* ``exponential`` (Gudmundson): ``sigma^2 exp(-r / L)``, rough at every scale (wave vectors a
  multivariate Student-t with one degree of freedom).

``L`` is ``correlation_m``, the distance where the correlation falls to 1/e in both.
"""

from __future__ import annotations

import numpy as np

from .errors import ConfigError

__all__ = ["ShadowField"]


class ShadowField:
    """One realisation of the shadowing field (dB), evaluated at 3-D ENU points.

    Parameters
    ----------
    sigma_db : float
        Standard deviation of the field.
    correlation_m : float
        Distance at which the correlation falls to 1/e.
    rng : numpy.random.Generator
        Source of the realisation.
    n_components : int
        Number of Fourier features (more: closer to Gaussian).
    kernel : {"gaussian", "exponential"}
        The covariance's shape.
    """

    def __init__(self, sigma_db: float, correlation_m: float, rng: np.random.Generator, n_components: int = 256,
                 kernel: str = "gaussian"):
        if sigma_db < 0 or correlation_m <= 0 or n_components < 1:
            raise ConfigError("ShadowField: need sigma_db >= 0, correlation_m > 0, n_components >= 1")
        if kernel not in ("gaussian", "exponential"):
            raise ConfigError(f"ShadowField: kernel={kernel!r} must be 'gaussian' or 'exponential'")
        self.sigma_db = float(sigma_db)
        self.correlation_m = float(correlation_m)
        g = rng.standard_normal((n_components, 3))
        if kernel == "exponential":
            u = rng.chisquare(1.0, n_components)
            self.wave_vectors = g / (correlation_m * np.sqrt(u))[:, None]
        else:
            self.wave_vectors = g * (np.sqrt(2.0) / correlation_m)
        self.phases = rng.uniform(0.0, 2.0 * np.pi, n_components)
        self._scale = self.sigma_db * np.sqrt(2.0 / n_components)

    @property
    def scale(self) -> float:
        """Amplitude of each Fourier feature: ``sigma_db sqrt(2 / n_components)``."""
        return self._scale

    def __call__(self, points_enu) -> np.ndarray:
        """Shadowing in dB at points of shape ``(..., 3)``."""
        p = np.asarray(points_enu, dtype=np.float64)
        if self.sigma_db == 0.0:
            return np.zeros(p.shape[:-1])
        arg = p @ self.wave_vectors.T + self.phases
        return self._scale * np.cos(arg).sum(axis=-1)
