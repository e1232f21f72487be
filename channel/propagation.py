"""Large-scale propagation: free-space loss and the two-ray ground reflection (Fresnel)."""

from __future__ import annotations

import numpy as np

__all__ = ["SPEED_OF_LIGHT_MPS", "wavelength_m", "free_space_gain_db", "fresnel_reflection", "two_ray_geometry",
           "roughness_factor"]

SPEED_OF_LIGHT_MPS = 299_792_458.0


def wavelength_m(carrier_hz: float) -> float:
    """Wavelength at the carrier."""
    return SPEED_OF_LIGHT_MPS / carrier_hz


def free_space_gain_db(distance_m, carrier_hz: float, exponent: float = 2.0) -> np.ndarray:
    """Path gain (negative dB) between isotropic antennas: ``-10 n log10(4 pi d / lambda)``.

    With ``exponent = 2`` this is Friis' free-space loss; other exponents keep the 1-m reference.
    Distances are floored at one wavelength.
    """
    lam = wavelength_m(carrier_hz)
    d = np.maximum(np.asarray(distance_m, dtype=np.float64), lam)
    return -(20.0 * np.log10(4.0 * np.pi / lam) + 10.0 * exponent * np.log10(d))


def fresnel_reflection(grazing_rad, carrier_hz: float, rel_permittivity: float, conductivity_s_m: float,
                       polarization: str = "vertical") -> np.ndarray:
    """Complex Fresnel reflection coefficient of a flat lossy ground at grazing angle ``psi``.

    Uses the complex relative permittivity ``eps_r - j 60 lambda sigma``; vertical polarisation
    shows the Brewster-angle dip, both tend to -1 at grazing incidence.
    """
    psi = np.asarray(grazing_rad, dtype=np.float64)
    eps = rel_permittivity - 1j * 60.0 * wavelength_m(carrier_hz) * conductivity_s_m
    s, c = np.sin(psi), np.cos(psi)
    root = np.sqrt(eps - c * c)
    if polarization == "vertical":
        return (eps * s - root) / (eps * s + root)
    return (s - root) / (s + root)


def roughness_factor(grazing_rad, carrier_hz: float, roughness_m: float) -> np.ndarray:
    """Ament's specular-reflection reduction for an rms ground height ``roughness_m``."""
    g = 4.0 * np.pi * roughness_m * np.sin(np.asarray(grazing_rad, dtype=np.float64)) / wavelength_m(carrier_hz)
    return np.exp(-0.5 * g * g)


def two_ray_geometry(tx_enu, rx_enu, ground_up_m: float = 0.0):
    """Direct and ground-reflected path lengths and the grazing angle over a flat ground.

    Returns
    -------
    d_direct_m, d_reflected_m, grazing_rad, image_rx_enu : numpy.ndarray
        ``image_rx_enu`` is the receiver mirrored in the ground (the reflected ray leaves the
        transmitter towards it); heights are floored at 1 cm above the ground.
    """
    tx = np.asarray(tx_enu, dtype=np.float64)
    rx = np.asarray(rx_enu, dtype=np.float64)
    h_tx = np.maximum(tx[..., 2] - ground_up_m, 0.01)
    h_rx = np.maximum(rx[..., 2] - ground_up_m, 0.01)
    horiz = np.hypot(rx[..., 0] - tx[..., 0], rx[..., 1] - tx[..., 1])
    d1 = np.sqrt(horiz ** 2 + (h_rx - h_tx) ** 2)
    d2 = np.sqrt(horiz ** 2 + (h_rx + h_tx) ** 2)
    psi = np.arctan2(h_rx + h_tx, horiz)
    image = np.array(rx, dtype=np.float64, copy=True)
    image[..., 2] = ground_up_m - h_rx
    return d1, d2, psi, image
