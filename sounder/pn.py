"""PN sequences: GNU Radio's Galois LFSR m-sequences (bit-exact) and Gold codes.

GNU Radio's ``glfsr`` is a right-shifting Galois LFSR: each step outputs the register's
lowest bit, shifts right, and XORs the mask in when that bit was 1. Its output obeys the
linear recurrence ``y[n+d] = XOR_j m[d-1-j] * y[n+j]`` (``m`` the mask bits, ``d`` the
degree), which is exactly the Fibonacci form that :func:`scipy.signal.max_len_seq`
computes in compiled code. Short sequences (up to ``2**16`` bits: 4095 take 0.7 ms) are
stepped in Python, which spares every receiver the import of ``scipy.signal`` (0.5-2.6 s
measured on the 2-core machine); longer ones simulate the first ``d`` steps and let scipy
do the rest.
"""

from __future__ import annotations

import functools

import numpy as np
from .errors import ConfigError

__all__ = ["DEFAULT_MASKS", "default_mask", "glfsr_bits", "gold", "gold_pair", "mseq"]

_PYTHON_STEPS_MAX = 1 << 16  # up to this many bits, stepping in Python beats importing scipy.signal

# GNU Radio 3.10's glfsr::glfsr_mask(degree) for degrees 2..20 (read from GNU Radio itself;
# tests/test_sounder_gr_interop.py checks the table against the installed GNU Radio).
DEFAULT_MASKS: dict[int, int] = {
    2: 0x3, 3: 0x5, 4: 0x9, 5: 0x12, 6: 0x21, 7: 0x41, 8: 0x8E, 9: 0x108, 10: 0x204,
    11: 0x402, 12: 0x829, 13: 0x100D, 14: 0x2015, 15: 0x4001, 16: 0x8016, 17: 0x10004,
    18: 0x20013, 19: 0x40013, 20: 0x80004,
}


def _check_degree(degree: int) -> int:
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)) or not 2 <= degree <= 20:
        raise ConfigError(f"PN degree={degree!r}: must be an integer in 2..20")
    return int(degree)


def default_mask(degree: int) -> int:
    """GNU Radio's default (primitive) feedback mask for *degree*."""
    return DEFAULT_MASKS[_check_degree(degree)]


def glfsr_bits(degree: int, mask: int, seed: int, n: int) -> np.ndarray:
    """The first *n* output bits (uint8 0/1) of GNU Radio's ``glfsr(mask, seed)``.

    Parameters
    ----------
    degree : int
        Register length (2..20).
    mask : int
        Feedback mask, GNU Radio's convention (bit ``i`` XORed into register bit ``i``).
    seed : int
        Initial register contents (non-zero).
    n : int
        Number of bits to produce.
    """
    degree = _check_degree(degree)
    if not 0 < mask < (1 << degree):
        raise ConfigError(f"PN mask={mask!r}: must be in 1..{(1 << degree) - 1} for degree {degree}")
    if not 0 < seed < (1 << degree):
        raise ConfigError(f"PN seed={seed!r}: must be non-zero and below 2**{degree}")
    if n < 0:
        raise ConfigError(f"n={n!r}: must be >= 0")
    state = int(seed)
    if n <= _PYTHON_STEPS_MAX:
        out = bytearray(n)
        for i in range(n):
            bit = state & 1
            state >>= 1
            if bit:
                state ^= mask
            out[i] = bit
        return np.frombuffer(bytes(out), dtype=np.uint8).copy()
    head = np.empty(degree, dtype=np.int8)
    for i in range(degree):  # the first `degree` Galois steps, in Python
        bit = state & 1
        state >>= 1
        if bit:
            state ^= mask
        head[i] = bit
    taps = [j for j in range(1, degree) if (mask >> (degree - 1 - j)) & 1]
    if not head.any():
        return np.zeros(n, dtype=np.uint8)  # the register emptied: zeros from here on
    if not (mask >> (degree - 1)) & 1 or not taps:
        # Not a full degree-d recurrence (or one scipy cannot express): step the register directly.
        out = np.empty(n, dtype=np.uint8)
        out[:degree] = head
        for i in range(degree, n):
            bit = state & 1
            state >>= 1
            if bit:
                state ^= mask
            out[i] = bit
        return out
    from scipy.signal import max_len_seq

    seq, _ = max_len_seq(degree, state=head.copy(), length=n, taps=taps)
    return seq.astype(np.uint8)


def mseq(degree: int, mask: int | None = None, seed: int = 1) -> np.ndarray:
    """One period (``2**degree - 1`` bits, uint8 0/1) of GNU Radio's ``glfsr_source_b``.

    Equals ``glfsr_source_b(degree, True, mask or 0, seed)`` bit for bit; ``mask=None``
    (or 0, as in GNU Radio) uses GNU Radio's default primitive mask for the degree.
    """
    degree = _check_degree(degree)
    if mask is None or mask == 0:
        mask = DEFAULT_MASKS[degree]
    return glfsr_bits(degree, int(mask), int(seed), (1 << degree) - 1)


def _decimate(bits: np.ndarray, q: int) -> np.ndarray:
    n = bits.size
    return bits[(np.arange(n, dtype=np.int64) * q) % n]


def _peak_cross(a: np.ndarray, b: np.ndarray) -> int:
    fa = np.fft.rfft(2.0 * a - 1.0)
    fb = np.fft.rfft(2.0 * b - 1.0)
    cc = np.fft.irfft(fa * np.conj(fb), n=a.size)
    return int(np.rint(np.max(np.abs(cc))))


@functools.lru_cache(maxsize=32)
def gold_pair(degree: int) -> tuple[int, int]:
    """The decimation ``q`` used to build degree's second sequence, and the pair's peak |cross-correlation|.

    For degrees not divisible by 4, ``q = 2**k + 1`` with ``gcd(degree, k) = 1`` (odd degree) or
    ``2`` (degree = 2 mod 4) gives a *preferred pair* (three-valued cross-correlation, peak
    ``1 + 2**floor((degree+2)/2)``). No preferred pair exists when 4 divides the degree (12, the
    AERPAW degree, included): there the decimation with the smallest peak among the classic
    candidates (``2**k + 1`` and ``2**(2k) - 2**k + 1``, coprime to the period) is chosen.
    """
    degree = _check_degree(degree)
    if degree < 3:
        raise ConfigError(f"gold codes need degree >= 3, got {degree}")
    n = (1 << degree) - 1
    u = mseq(degree)
    candidates = []
    for k in range(1, degree):
        for q in ((1 << k) + 1, (1 << (2 * k)) - (1 << k) + 1):
            q %= n
            if q > 1 and np.gcd(q, n) == 1 and q not in candidates:
                candidates.append(q)
    best = min(candidates, key=lambda q: (_peak_cross(u, _decimate(u, q)), q))
    return best, _peak_cross(u, _decimate(u, best))


def gold(degree: int, index: int, mask: int | None = None, seed: int = 1) -> np.ndarray:
    """Gold code number *index* (uint8 0/1, one period of ``2**degree - 1`` chips).

    The family is ``{u, v, u ^ roll(v, k) for k in 0..N-1}`` with ``u = mseq(degree, mask, seed)``
    and ``v`` its decimation by :func:`gold_pair`'s ``q``: index 0 is ``u`` itself (so rover 0
    transmits AERPAW's sequence), index 1 is ``v``, index ``2 + k`` is ``u ^ roll(v, -k)``.
    ``2**degree + 1`` codes in all; any two have a peak periodic cross-correlation of at most
    ``gold_pair(degree)[1]`` (65 for degree 11, 127 for degree 12, against a peak of ``N``).
    """
    degree = _check_degree(degree)
    if degree < 3:
        raise ConfigError(f"gold codes need degree >= 3, got {degree}")
    n = (1 << degree) - 1
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index <= n + 1:
        raise ConfigError(f"gold index={index!r}: must be an integer in 0..{n + 1} for degree {degree}")
    u = mseq(degree, mask, seed)
    if index == 0:
        return u
    q, _ = gold_pair(degree)
    v = _decimate(mseq(degree), q)
    if index == 1:
        return v
    return (u ^ np.roll(v, -(int(index) - 2))).astype(np.uint8)
