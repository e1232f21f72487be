"""The sounder transmitter: AERPAW's GNU Radio TX chain, streaming and chunk-independent.

The chain is ``glfsr_source_b -> chunks_to_symbols((-1, 1)) -> upsample x sps ([1] + [0]*(sps-1))
-> RRC (gain sps) -> x amplitude``. The waveform is a deterministic function of the sample index:
after a start-up transient of ``ntaps - 1`` samples (the filter filling from zeros, as in GNU
Radio) it is periodic with one PN period. So the transmitter precomputes the transient and one
steady period once and serves any chunk by indexing; output never depends on chunk sizes.
"""

from __future__ import annotations

import numpy as np

from .config import SounderConfig
from .convert import fc32_to_sc16
from .errors import ConfigError
from .rrc import rrc_taps

__all__ = ["Transmitter", "waveform_period"]


def _shape(config: SounderConfig) -> tuple[np.ndarray, np.ndarray]:
    """(start, period): samples 0..ntaps-2 of the stream, and one steady period (float64, real)."""
    taps = rrc_taps(config.sps, config.sample_rate_hz, config.chip_rate_hz, config.rolloff, config.ntaps)
    chips = config.chips().astype(np.float64)
    n_period = config.period_samples
    sps = config.sps
    # Enough whole periods of chips that the transient has passed before the last period.
    reps = 2 + (taps.size // n_period) + 1
    tiled = np.tile(chips, reps)
    # Polyphase upsample-and-filter (what scipy.signal.upfirdn does, without importing
    # scipy.signal): output phase r at chip m is sum_j taps[r + sps*j] * chips[m - j].
    y = np.zeros(reps * n_period, dtype=np.float64)
    for r in range(min(sps, taps.size)):
        y[r::sps] = np.convolve(tiled, taps[r::sps])[: tiled.size]
    y *= config.amplitude
    start = y[: taps.size - 1].copy()
    last = (reps - 1) * n_period
    period = np.empty(n_period, dtype=np.float64)
    period[:] = y[last: last + n_period]
    # y[last + i] is the steady waveform at index last + i, i.e. at phase i (last % n_period == 0).
    return start, period


def waveform_period(config: SounderConfig = SounderConfig()) -> np.ndarray:
    """One steady-state period of the transmitted waveform (complex64), starting at phase 0."""
    return _shape(config)[1].astype(np.complex64)


class Transmitter:
    """Streaming PN sounder transmitter.

    Parameters
    ----------
    config : SounderConfig
        Waveform parameters (defaults are AERPAW's).

    Attributes
    ----------
    sample_index : int
        Samples produced so far (the index of the next sample).
    """

    def __init__(self, config: SounderConfig = SounderConfig()) -> None:
        if not isinstance(config, SounderConfig):
            raise ConfigError(f"Transmitter: config must be a SounderConfig, got {type(config).__name__}")
        self.config = config
        start, period = _shape(config)
        self._start = start.astype(np.complex64)
        self._period = period.astype(np.complex64)
        self.sample_index = 0

    def _at(self, first: int, n: int) -> np.ndarray:
        out = np.empty(n, dtype=np.complex64)
        n_start = self._start.size
        k = 0
        if first < n_start:  # the start-up transient
            k = min(n, n_start - first)
            out[:k] = self._start[first: first + k]
        n_period = self._period.size
        pos = first + k
        while k < n:
            phase = pos % n_period
            take = min(n - k, n_period - phase)
            out[k: k + take] = self._period[phase: phase + take]
            k += take
            pos += take
        return out

    def generate(self, n: int) -> np.ndarray:
        """The next *n* samples (complex64)."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ConfigError(f"Transmitter.generate: n={n!r} must be a non-negative integer")
        out = self._at(self.sample_index, int(n))
        self.sample_index += int(n)
        return out

    def generate_sc16(self, n: int) -> np.ndarray:
        """The next *n* samples as int16 I/Q, shape ``(n, 2)``, full scale 32767."""
        return fc32_to_sc16(self.generate(n))

    def reset(self) -> None:
        """Restart the stream at sample 0."""
        self.sample_index = 0
