"""Transmitter: the AERPAW chain against a plain numpy reference, chunk independence, sc16, RRC taps."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sounder import ConfigError, SounderConfig, Transmitter, rrc_taps
from sounder.convert import fc32_to_sc16
from sounder.tx import waveform_period

__all__: list[str] = []


def reference_chain(config: SounderConfig, n: int) -> np.ndarray:
    """chunks_to_symbols -> upsample ([1]+[0]*(sps-1)) -> RRC(gain sps) -> x amplitude, in numpy."""
    chips = config.chips().astype(np.float64)
    reps = n // config.period_samples + 2
    up = np.zeros(reps * config.period_samples)
    up[:: config.sps] = np.tile(chips, reps)
    taps = rrc_taps(config.sps, config.sample_rate_hz, config.chip_rate_hz, config.rolloff, config.ntaps)
    return (np.convolve(up, taps)[:n] * config.amplitude).astype(np.complex64)


@pytest.mark.parametrize("config", [SounderConfig(), SounderConfig(gold_index=7),
                                    SounderConfig(pn_degree=7, sps=4, ntaps=33, rolloff=0.35, amplitude=0.25)])
def test_matches_reference_chain(config):
    n = 3 * config.period_samples + 1000
    got = Transmitter(config).generate(n)
    ref = reference_chain(config, n)
    assert got.dtype == np.complex64
    assert np.max(np.abs(got - ref)) <= 1e-6 * np.max(np.abs(ref))


def test_periodic_after_transient_and_power():
    config = SounderConfig()
    x = Transmitter(config).generate(3 * config.period_samples)
    p = config.period_samples
    np.testing.assert_array_equal(x[p: 2 * p], x[2 * p: 3 * p])
    np.testing.assert_array_equal(waveform_period(config), x[p: 2 * p])
    assert np.all(x.imag == 0)
    # RMS of the shaped chips: amplitude * sqrt(sum over a period of RRC energy / sps) ~ amplitude
    assert np.sqrt(np.mean(np.abs(x[p:]) ** 2)) == pytest.approx(0.6, rel=0.01)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=70000), min_size=1, max_size=8))
def test_chunk_sizes_do_not_matter(sizes):
    config = SounderConfig()
    total = sum(sizes)
    once = Transmitter(config).generate(total)
    tx = Transmitter(config)
    parts = [tx.generate(k) for k in sizes]
    np.testing.assert_array_equal(np.concatenate(parts), once)
    assert tx.sample_index == total


def test_sc16_output_and_reset():
    tx = Transmitter()
    x = tx.generate(10000)
    tx.reset()
    s = tx.generate_sc16(10000)
    assert s.dtype == np.int16 and s.shape == (10000, 2)
    np.testing.assert_array_equal(s[:, 0], np.rint(x.real.astype(np.float64) * 32767).astype(np.int16))
    assert np.all(s[:, 1] == 0)
    np.testing.assert_array_equal(s, fc32_to_sc16(x))
    assert np.abs(s).max() < 32767  # the default waveform (peak 0.911) does not clip


def test_generate_rejects_bad_sizes():
    with pytest.raises(ConfigError):
        Transmitter().generate(-1)
    with pytest.raises(ConfigError):
        Transmitter("not a config")


def test_rrc_taps_properties():
    taps = rrc_taps(16, 2e6, 125e3, 0.99, 161)
    assert taps.dtype == np.float64 and taps.size == 161
    assert taps.sum() == pytest.approx(16)
    np.testing.assert_allclose(taps, taps[::-1], atol=1e-12)
    assert rrc_taps(1, 2e6, 125e3, 0.5, 40).size == 41  # ntaps | 1, as GNU Radio
    # Nyquist: RRC * RRC sampled at the symbol rate is ~ an impulse
    h = np.convolve(rrc_taps(1, 8, 1, 0.5, 401), rrc_taps(1, 8, 1, 0.5, 401))
    c = h.size // 2
    isi = h[c % 8:: 8]
    isi = np.abs(np.delete(isi, c // 8)) / h[c]
    assert isi.max() < 2e-3
    for bad in [(1, 0, 1, 0.5, 11), (1, 2, 1, 0.0, 11), (1, 2, 1, 0.5, 0)]:
        with pytest.raises(ConfigError):
            rrc_taps(*bad)
