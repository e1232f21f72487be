"""PN sequences: the defining m-sequence properties, the Galois LFSR reference, Gold codes, config."""

from __future__ import annotations

import numpy as np
import pytest

from sounder import ConfigError, SounderConfig, gold, mseq
from sounder.pn import DEFAULT_MASKS, glfsr_bits, gold_pair

__all__: list[str] = []


def galois_reference(degree: int, mask: int, seed: int, n: int) -> np.ndarray:
    """GNU Radio's glfsr::next_bit, step by step: output the low bit, shift right, XOR the mask."""
    state, out = seed, np.empty(n, np.uint8)
    for i in range(n):
        bit = state & 1
        state >>= 1
        if bit:
            state ^= mask
        out[i] = bit
    return out


def periodic_autocorrelation(bits: np.ndarray) -> np.ndarray:
    s = 2.0 * bits - 1.0
    f = np.fft.fft(s)
    return np.rint(np.fft.ifft(f * np.conj(f)).real).astype(np.int64)


@pytest.mark.parametrize("degree", range(2, 21))
def test_mseq_is_maximal_length(degree):
    bits = mseq(degree)
    n = (1 << degree) - 1
    assert bits.dtype == np.uint8 and bits.shape == (n,)
    assert int(bits.sum()) == 1 << (degree - 1)  # balance: one more 1 than 0
    ac = periodic_autocorrelation(bits)
    assert ac[0] == n
    assert np.all(ac[1:] == -1)  # two-valued periodic autocorrelation


@pytest.mark.parametrize("degree", [2, 5, 9, 12, 14])
def test_mseq_matches_galois_reference(degree, rng):
    n = (1 << degree) - 1
    seeds = [1, n] + [int(s) for s in rng.integers(1, n + 1, 3)]
    for seed in seeds:
        np.testing.assert_array_equal(mseq(degree, seed=seed), galois_reference(degree, DEFAULT_MASKS[degree], seed, n))


def test_any_mask_matches_reference(rng):
    # Random (mostly non-primitive) masks, with and without the top bit (the two code paths).
    for _ in range(40):
        degree = int(rng.integers(2, 13))
        mask = int(rng.integers(1, 1 << degree))
        seed = int(rng.integers(1, 1 << degree))
        n = int(rng.integers(0, 3 * (1 << degree)))
        np.testing.assert_array_equal(glfsr_bits(degree, mask, seed, n), galois_reference(degree, mask, seed, n))


def test_long_sequences_take_the_scipy_path(rng):
    # Beyond 2**16 bits the recurrence runs in scipy.signal.max_len_seq; it must equal the register.
    for mask in (DEFAULT_MASKS[17], int(rng.integers(1 << 16, 1 << 17)), (1 << 16) | 1, 1 << 16):
        np.testing.assert_array_equal(glfsr_bits(17, mask, 5, 70000), galois_reference(17, mask, 5, 70000))


def test_prefix_property_and_periodicity():
    # Generating more bits never changes the earlier ones, and the sequence repeats every period.
    long = glfsr_bits(10, DEFAULT_MASKS[10], 7, 5000)
    np.testing.assert_array_equal(glfsr_bits(10, DEFAULT_MASKS[10], 7, 1234), long[:1234])
    np.testing.assert_array_equal(long[1023:2046], long[:1023])


def test_mask_zero_means_default():
    np.testing.assert_array_equal(mseq(12, mask=0), mseq(12))
    np.testing.assert_array_equal(mseq(12, mask=0x829), mseq(12))


def test_aerpaw_sequence_start():
    # GNU Radio 3.10.5 glfsr_source_b(12, True, 0, 1), first 24 bits (read from GNU Radio).
    expected = [1, 1, 1, 1, 0, 1, 1, 1, 0, 0, 1, 1, 1, 1, 1, 1, 1, 0, 1, 0, 0, 1, 0, 1]
    np.testing.assert_array_equal(mseq(12)[:24], expected)


@pytest.mark.parametrize("degree,expected_peak", [(5, 9), (6, 17), (7, 17), (9, 33), (10, 65), (11, 65)])
def test_preferred_pairs_reach_gold_bound(degree, expected_peak):
    q, peak = gold_pair(degree)
    assert peak == expected_peak  # 1 + 2**floor((n+2)/2)
    assert np.gcd(q, (1 << degree) - 1) == 1


def _cross_peaks(codes: list[np.ndarray]) -> int:
    spectra = [np.fft.fft(2.0 * c - 1.0) for c in codes]
    peak = 0
    for i in range(len(codes)):
        for j in range(i + 1, len(codes)):
            cc = np.fft.ifft(spectra[i] * np.conj(spectra[j])).real
            peak = max(peak, int(np.rint(np.abs(cc).max())))
    return peak


def test_gold_family_cross_correlation_degree7():
    n = 127
    codes = [gold(7, k) for k in range(n + 2)]
    assert len({c.tobytes() for c in codes}) == n + 2
    assert _cross_peaks(codes[:40]) <= 17
    # periodic autocorrelation sidelobes are bounded the same way
    ac = periodic_autocorrelation(codes[5])
    assert ac[0] == n and np.abs(ac[1:]).max() <= 17


def test_gold_degree12_codes_are_separable(rng):
    # No preferred pair exists for degree 12; the chosen pair peaks at 127 = -30.2 dB below 4095.
    q, peak = gold_pair(12)
    assert peak <= 129
    idx = [0, 1] + [int(k) for k in rng.choice(4095, 6, replace=False) + 2]
    codes = [gold(12, k) for k in idx]
    assert _cross_peaks(codes) <= 129 + 126  # every pair within the family bound measured here
    np.testing.assert_array_equal(gold(12, 0), mseq(12))


def test_pn_errors():
    for bad in (1, 21, 2.5, True):
        with pytest.raises(ConfigError, match="degree"):
            mseq(bad)
    with pytest.raises(ConfigError, match="seed"):
        mseq(5, seed=0)
    with pytest.raises(ConfigError, match="mask"):
        mseq(5, mask=1 << 5)
    with pytest.raises(ConfigError, match="index"):
        gold(5, 34)
    with pytest.raises(ConfigError, match="degree"):
        gold(2, 0)


def test_config_defaults_and_derived():
    c = SounderConfig()
    assert c.period_samples == 65520 and c.n_chips == 4095
    assert c.chip_rate_hz == 125e3
    assert c.period_s == pytest.approx(32.76e-3)
    chips = c.chips()
    assert chips.dtype == np.int8 and set(np.unique(chips)) == {-1, 1}
    np.testing.assert_array_equal(chips, 2 * mseq(12).astype(np.int8) - 1)
    np.testing.assert_array_equal(SounderConfig(gold_index=3).bits(), gold(12, 3))
    assert not chips.flags.writeable


@pytest.mark.parametrize("field,value", [
    ("sample_rate_hz", 0.0), ("sample_rate_hz", float("nan")), ("sps", 0), ("sps", 2.0), ("rolloff", 0.0),
    ("rolloff", 1.5), ("ntaps", 0), ("pn_degree", 1), ("pn_degree", 21), ("pn_mask", 1 << 12), ("pn_seed", 0),
    ("gold_index", -1), ("gold_index", 4098), ("amplitude", 0.0), ("amplitude", float("inf")),
])
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        SounderConfig(**{field: value})
