"""A model of the sounder's estimator: what ``power_db``/``quality_db`` read for a given signal and noise.

AERPAW's receiver correlates one 4095-chip period (chip-rate samples after the RRC matched
filter), rolls the vector so ``argmax|c|`` sits at index 2 and reports

* ``power_db = 20 log10|c1 + c2 + c3| - gain_rx_db``
* ``quality_db = 20 log10|c1 + c2 + c3| - 20 log10|mean(c[2000:3000])|``.

With a signal of correlation amplitude ``A`` (the noiseless ``power_db`` is ``20 log10 A``)
and white noise of per-bin variance ``s2`` (both on the ``power_db`` scale), the model draws,
per period:

* the signal peak ``A e^{j theta} + n`` (three bins of noise in the sum);
* the largest of the other ``N - 1`` noise bins (exact extreme-value draw) plus two neighbours;
  the receiver keeps whichever peak is larger (a lost signal locks onto noise);
* the window mean ``-A/N e^{j theta} + m``, ``m ~ CN(0, s2 / 1000)``: the m-sequence's -1
  sidelobes make a locked period saturate at ``20 log10 N = 72.2 dB``.

``noise_bin_db`` relates to the IQ noise variance ``sigma2`` (per complex sample, at the
receiver's 30-dB reference) by ``10 log10(N * sum(h^2) * sigma2) - 30`` with ``h`` the
receiver's unit-sum RRC taps (:func:`iq_noise_to_bin_db`); the calibration against the real
receiver is in ``tests/test_channel_fidelity.py``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import special

from sounder.config import SounderConfig

__all__ = ["REF_POWER_DB", "REF_GAIN_RX_DB", "iq_noise_to_bin_db", "estimate", "snr_chip_db", "MEAN_WINDOW",
           "DRAWS_PER_PERIOD", "decorrelated_bin_db", "waveform_power_db"]

REF_POWER_DB = 37.8          # power_db of the default waveform received unattenuated at gain_rx_db = 30
REF_GAIN_RX_DB = 30.0
MEAN_WINDOW = 1000           # bins in AERPAW's c[2000:3000] window
DRAWS_PER_PERIOD = 13        # standard normals per period (phase 2, three CN pairs 6, max 1, its phase 2, window 2)


@functools.lru_cache(maxsize=16)
def _rrc_energy(config: SounderConfig) -> float:
    from sounder.rrc import rrc_taps

    taps = rrc_taps(1.0, config.sample_rate_hz, config.chip_rate_hz, config.rolloff, config.ntaps)
    return float(np.sum(taps * taps))


def iq_noise_to_bin_db(sigma2_db, config: SounderConfig = SounderConfig()):
    """Per-bin correlation noise (``power_db`` scale) for IQ noise of variance ``sigma2_db`` (dB)."""
    return np.asarray(sigma2_db) + 10.0 * math.log10(config.n_chips * _rrc_energy(config)) - REF_GAIN_RX_DB


@functools.lru_cache(maxsize=16)
def waveform_power_db(config: SounderConfig = SounderConfig()) -> float:
    """Mean power (dB) per complex sample of the sounder's transmitted waveform (``REF_POWER_DB``'s)."""
    from sounder.tx import waveform_period

    w = waveform_period(config)
    return float(10.0 * math.log10(np.mean(np.abs(w) ** 2)))


def decorrelated_bin_db(signal_db, config: SounderConfig = SounderConfig()):
    """Per-bin correlation level (``power_db`` scale) of a period whose signal lost its coherence.

    A signal that would read ``signal_db`` at the correlation peak, once decorrelated (the
    receiver's loops off the carrier), still carries its energy: to the correlator it is white
    noise of the waveform's sample power at that gain, ``iq_noise_to_bin_db(signal_db -
    REF_POWER_DB + waveform_power_db)``, about 48 dB under the peak for the default waveform
    (4095 chips of processing gain and the three-bin peak sum), so it reads about 39 dB under
    the peak.
    """
    return np.asarray(signal_db) - REF_POWER_DB + iq_noise_to_bin_db(waveform_power_db(config), config)


def snr_chip_db(signal_db, noise_bin_db, config: SounderConfig = SounderConfig()):
    """Per-chip SNR after the matched filter (the receiver's ``snr_db``): ``(A/N)^2 / (s2/N)``."""
    return np.asarray(signal_db) - np.asarray(noise_bin_db) - 10.0 * math.log10(config.n_chips)


def estimate(signal_db, noise_bin_db, rng: np.random.Generator, n_chips: int = 4095):
    """Draw ``power_db``, ``quality_db`` for periods with noiseless power ``signal_db``.

    Parameters
    ----------
    signal_db : array_like
        Noiseless ``power_db`` of each period (``-inf`` for no signal).
    noise_bin_db : array_like or float
        Per-bin correlation noise power on the same scale.
    rng : numpy.random.Generator
        Source of the estimator noise: ``DRAWS_PER_PERIOD`` standard normals per period, in
        period order, so consecutive calls over parts of a sequence draw what one call over
        the whole sequence draws (the phases and the extreme-value draw are taken from normals).
    n_chips : int
        Code length.

    Returns
    -------
    power_db, quality_db : numpy.ndarray
    """
    sig = np.atleast_1d(np.asarray(signal_db, dtype=np.float64))
    n = sig.size
    s2 = 10.0 ** (np.broadcast_to(np.asarray(noise_bin_db, dtype=np.float64), sig.shape) / 10.0)
    s = np.sqrt(s2)
    amp = np.where(np.isfinite(sig), 10.0 ** (sig / 20.0), 0.0)
    # a fixed number of standard normals per period, drawn row by row: periods measured in
    # batches of any size read the same numbers as one call over all of them
    z = rng.standard_normal((n, DRAWS_PER_PERIOD)).reshape(sig.shape + (DRAWS_PER_PERIOD,))

    def cn(var, col):  # CN(0, var) from columns col, col + 1
        return np.sqrt(var / 2.0) * (z[..., col] + 1j * z[..., col + 1])

    def unit(col):  # a uniform phase: the direction of a circular normal
        w = z[..., col] + 1j * z[..., col + 1]
        mag = np.abs(w)
        return np.where(mag > 0.0, w / np.where(mag > 0.0, mag, 1.0), 1.0)

    rot = unit(0)
    centre = amp * rot + cn(s2, 2)
    sig_sum = centre + cn(2.0 * s2, 4)
    # largest |.| of N-1 iid CN(0, s2) bins: |n|^2 ~ Exp(s2), so P(max^2 < x) = (1 - e^{-x/s2})^(N-1);
    # u = Phi(z6) is uniform, and -log(1 - u^(1/(N-1))) is taken in logs (no rounding of u to 1)
    log_u = special.log_ndtr(z[..., 6])
    max_mag = s * np.sqrt(-np.log(np.maximum(-np.expm1(log_u / (n_chips - 1)), 1e-300)))
    noise_sum = max_mag * unit(7) + cn(2.0 * s2, 9)
    peak = np.where(np.abs(centre) >= max_mag, sig_sum, noise_sum)
    mean = -(amp / n_chips) * rot + cn(s2 / MEAN_WINDOW, 11)
    peak_db = 20.0 * np.log10(np.maximum(np.abs(peak), 1e-300))
    mean_db = 20.0 * np.log10(np.maximum(np.abs(mean), 1e-300))
    return peak_db, peak_db - mean_db
