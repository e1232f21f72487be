"""The sounder's configuration: one frozen record shared by the transmitter and both receivers.

Defaults are the 2023 AERPAW channel sounder's: 2 MS/s, 16 samples per chip (125 kchip/s),
a root-raised-cosine pulse with roll-off 0.99 over 161 taps, and GNU Radio's degree-12
m-sequence (mask 0x829, seed 1; 4095 chips), scaled by 0.6.
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

__all__ = ["SounderConfig", "MAX_SAMPLE_RATE_HZ", "MAX_AMPLITUDE"]

#: the fastest sample rate a :class:`SounderConfig` takes (Hz)
MAX_SAMPLE_RATE_HZ = 1e9
#: the largest linear amplitude (full scale is 1; far below float32's range)
MAX_AMPLITUDE = 1e6


@dataclass(frozen=True)
class SounderConfig:
    """Waveform parameters of the PN channel sounder (defaults are AERPAW's).

    Attributes
    ----------
    sample_rate_hz : float
        Complex sample rate of the baseband IQ. ``sample_rate_hz``, ``rolloff`` and ``amplitude``
        take any real number (numpy scalars too; not a bool) and are stored as ``float``.
    sps : int
        Samples per chip (the upsampling factor).
    rolloff : float
        Root-raised-cosine excess bandwidth, in (0, 1].
    ntaps : int
        Number of RRC taps (odd keeps the filter's delay an integer number of samples).
    pn_degree : int
        Degree of the LFSR (the sequence has ``2**pn_degree - 1`` chips), 2..20.
    pn_mask : int or None
        Feedback mask in GNU Radio's convention; ``None`` uses GNU Radio's default for the degree.
        With ``gold_index`` only the default is allowed (``None`` or its value): the Gold family
        pairs the default m-sequence with its decimation (:func:`sounder.pn.gold_pair`), and another
        mask's sequence loses the family's cross-correlation bound.
    pn_seed : int
        Initial LFSR state (non-zero). With ``gold_index`` it seeds the family's first sequence
        ``u`` (:func:`sounder.pn.gold`), so Gold code 0 is this configuration's m-sequence.
    gold_index : int or None
        ``None`` transmits the m-sequence; ``k`` transmits Gold code ``k`` (several rovers;
        ``pn_degree >= 3``).
    amplitude : float
        Linear scale applied after pulse shaping.
    """

    sample_rate_hz: float = 2e6
    sps: int = 16
    rolloff: float = 0.99
    ntaps: int = 161
    pn_degree: int = 12
    pn_mask: int | None = None
    pn_seed: int = 1
    gold_index: int | None = None
    amplitude: float = 0.6

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"SounderConfig.{name}={getattr(self, name)!r}: {why}")

        def real(value) -> bool:  # a real number of any type (numpy's included), not a bool
            return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))

        if not (real(self.sample_rate_hz) and math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0):
            raise bad("sample_rate_hz", "must be a positive finite number")
        # no radio the sounder runs on samples faster (a B205mini: 61.44 MS/s); 1e12 had made
        # `foxhunt tx --seconds 0.01` write 80 GB, and 1e300 gave 1e-296-s periods
        if self.sample_rate_hz > MAX_SAMPLE_RATE_HZ:
            raise bad("sample_rate_hz", f"must be at most {MAX_SAMPLE_RATE_HZ:g} Hz")
        for name in ("sps", "ntaps", "pn_degree", "pn_seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise bad(name, "must be an integer")
        if self.sps < 1:
            raise bad("sps", "must be >= 1")
        if self.ntaps < 1:
            raise bad("ntaps", "must be >= 1")
        if not (real(self.rolloff) and 0.0 < self.rolloff <= 1.0):
            raise bad("rolloff", "must be a number in (0, 1]")
        if not 2 <= self.pn_degree <= 20:
            raise bad("pn_degree", "must be in 2..20")
        if self.pn_mask is not None:
            if isinstance(self.pn_mask, bool) or not isinstance(self.pn_mask, (int, np.integer)):
                raise bad("pn_mask", "must be an integer or None")
            if not 0 < self.pn_mask < (1 << self.pn_degree):
                raise bad("pn_mask", f"must be in 1..{(1 << self.pn_degree) - 1} for degree {self.pn_degree}")
        if not 0 < self.pn_seed < (1 << self.pn_degree):
            raise bad("pn_seed", f"must be non-zero and below 2**{self.pn_degree}")
        if self.gold_index is not None:
            if isinstance(self.gold_index, bool) or not isinstance(self.gold_index, (int, np.integer)):
                raise bad("gold_index", "must be an integer or None")
            if self.pn_degree < 3:
                # sounder.pn.gold: no decimation of a degree-2 m-sequence gives a second sequence
                raise bad("gold_index", f"Gold codes need pn_degree >= 3, got pn_degree={self.pn_degree}")
            if not 0 <= self.gold_index < (1 << self.pn_degree) + 1:
                raise bad("gold_index", f"must be in 0..{1 << self.pn_degree} for degree {self.pn_degree}")
            from .pn import default_mask

            if self.pn_mask is not None and self.pn_mask != default_mask(self.pn_degree):
                # gold() builds v from the default m-sequence: another u breaks the Gold bound
                raise bad("pn_mask", f"Gold codes (gold_index={self.gold_index}) use the default mask "
                          f"{default_mask(self.pn_degree):#x} for degree {self.pn_degree}; leave pn_mask None")
        if not (real(self.amplitude) and math.isfinite(self.amplitude) and 0 < self.amplitude <= MAX_AMPLITUDE):
            # beyond float32's range the waveform became -inf with exit 0 (1e300)
            raise bad("amplitude", f"must be a positive number of at most {MAX_AMPLITUDE:g}")
        for name in ("sample_rate_hz", "rolloff", "amplitude"):
            # a numpy scalar is stored as a Python float: numpy 2 keeps float32 arithmetic (an
            # np.float32 rate would make t_s = index / rate a float32)
            if type(getattr(self, name)) is not float:
                object.__setattr__(self, name, float(getattr(self, name)))

    # ---- derived -------------------------------------------------------------------------
    @property
    def chip_rate_hz(self) -> float:
        """Chips per second (``sample_rate_hz / sps``)."""
        return self.sample_rate_hz / self.sps

    @property
    def n_chips(self) -> int:
        """Chips per period (``2**pn_degree - 1``)."""
        return (1 << self.pn_degree) - 1

    @property
    def period_samples(self) -> int:
        """Samples per PN period (65520 for the defaults)."""
        return self.n_chips * self.sps

    @property
    def period_s(self) -> float:
        """Duration of one PN period in seconds (32.76 ms for the defaults)."""
        return self.period_samples / self.sample_rate_hz

    def bits(self) -> np.ndarray:
        """One period of the code as uint8 0/1 (a read-only array)."""
        return _bits(self.pn_degree, self.pn_mask, self.pn_seed, self.gold_index)

    def chips(self) -> np.ndarray:
        """One period of the code as int8 +-1 (bit 0 -> -1, bit 1 -> +1, as ``chunks_to_symbols((-1, 1))``)."""
        return _chips(self.pn_degree, self.pn_mask, self.pn_seed, self.gold_index)


@functools.lru_cache(maxsize=64)
def _bits(degree: int, mask: int | None, seed: int, gold_index: int | None) -> np.ndarray:
    from .pn import gold, mseq

    if gold_index is None:
        out = mseq(degree, mask=mask, seed=seed)
    else:
        out = gold(degree, gold_index, mask=mask, seed=seed)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=64)
def _chips(degree: int, mask: int | None, seed: int, gold_index: int | None) -> np.ndarray:
    out = (2 * _bits(degree, mask, seed, gold_index).astype(np.int8) - 1).astype(np.int8)
    out.setflags(write=False)
    return out
