"""The faithful (aerpaw) receiver on synthetic channels with known attenuation, AWGN, CFO, delay.

Tolerances: with no noise the chain is deterministic, so levels are checked to 0.05 dB; with
AWGN the medians over >= 10 periods are checked to 0.3 dB (the spread per period at the
SNRs used is < 0.2 dB).

Timing: the chain has no timing recovery (``keep_one_in_n`` keeps a fixed sample phase). For
fractional delays and a +-20 ppm sample-clock offset the per-period readings are pinned to a
loop-free numpy model of the same blocks (delay 33, RRC by convolution, keep 15 mod 16, causal
correlator, AERPAW's formulas). On a real-valued (zero-CFO) input the FLL and Costas errors are
zero, so that model is exact, and the physical fact it shows is that ``c[1]+c[2]+c[3]``
gathers nearly all of a Nyquist pulse's energy at any sampling phase: measured -0.023 to +0.046
dB against the aligned reading over all delays.
"""

from __future__ import annotations

import numpy as np
import pytest

from sounder import ConfigError, InputError, Receiver, SounderConfig, Transmitter, rrc_taps
from sounder.rx_aerpaw import AerpawReceiver
from sounder.tx import waveform_period

__all__: list[str] = []

P = SounderConfig().period_samples
CLEAN_POWER_DB = 37.786  # the GNU Radio chain on the default waveform at gain_rx_db=30
CLEAN_QUALITY_DB = 72.221


@pytest.fixture(scope="module")
def tx12() -> np.ndarray:
    return Transmitter().generate(12 * P)


def channel(x, rng, atten_db=0.0, cfo_hz=0.0, sigma=0.0, delay=0):
    """Attenuation, carrier offset, integer-sample delay and complex AWGN of std *sigma*."""
    n = x.size
    y = x * 10 ** (-atten_db / 20) * np.exp(2j * np.pi * cfo_hz * np.arange(n) / 2e6)
    if delay:
        y = np.concatenate([np.zeros(delay, y.dtype), y[:-delay]])
    if sigma:
        y = y + sigma * (rng.standard_normal(n) + 1j * rng.standard_normal(n)) / np.sqrt(2)
    return y.astype(np.complex64)


def test_clean_reads_aerpaw_levels(tx12):
    ms = AerpawReceiver().process(tx12)
    assert len(ms) == 12
    for k, m in enumerate(ms):
        assert m.period == k and m.sample_index == k * P and m.t_s == pytest.approx(k * 0.03276)
    steady = ms[1:]
    assert all(m.locked for m in steady)
    assert np.allclose([m.power_db for m in steady], CLEAN_POWER_DB, atol=0.01)
    assert np.allclose([m.quality_db for m in steady], CLEAN_QUALITY_DB, atol=0.01)
    assert all(m.delay_chips == 10.0 for m in steady)  # TX+RX filter delays + the FLL's history
    assert all(m.cfo_hz == 0.0 for m in steady)


@pytest.mark.parametrize("atten_db", [6.0, 20.0])
def test_attenuation_reads_37_8_minus_a(tx12, rng, atten_db):
    ms = AerpawReceiver().process(channel(tx12[: 6 * P], rng, atten_db))
    assert np.allclose([m.power_db for m in ms[1:]], CLEAN_POWER_DB - atten_db, atol=0.05)


def test_gain_rx_shifts_power(tx12):
    a = AerpawReceiver(gain_rx_db=30.0).process(tx12[: 3 * P])
    b = AerpawReceiver(gain_rx_db=41.5).process(tx12[: 3 * P])
    assert b[2].power_db == pytest.approx(a[2].power_db - 11.5)
    assert b[2].quality_db == a[2].quality_db


def test_awgn_at_known_snr_stays_locked(tx12, rng):
    # 30 dB attenuation, sigma 0.03: per-sample SNR 10*log10(0.36e-3/0.9e-3) = -4 dB, Ec/N0 ~ +8 dB.
    ms = AerpawReceiver().process(channel(tx12, rng, 30.0, 0.0, 0.03))[2:]
    assert all(m.locked for m in ms)
    assert abs(np.median([m.power_db for m in ms]) - (CLEAN_POWER_DB - 30)) < 0.3
    assert 65.0 < np.median([m.quality_db for m in ms]) < 72.3
    assert 5.0 < np.median([m.snr_db for m in ms]) < 11.0


@pytest.mark.parametrize("cfo_hz", [-2000.0, 2000.0, 8000.0])
def test_carrier_offset_is_tracked(tx12, rng, cfo_hz):
    ms = AerpawReceiver().process(channel(tx12[: 8 * P], rng, 0.0, cfo_hz, 0.01))
    # The Costas loop (bandwidth 0.5 at the chip rate) makes the instantaneous estimate jitter
    # by tens of Hz; its median over the periods is within 25 Hz.
    for m in ms[2:]:
        assert m.locked
        assert m.cfo_hz == pytest.approx(cfo_hz, abs=200.0)
        assert m.power_db == pytest.approx(CLEAN_POWER_DB, abs=0.1)
    assert np.median([m.cfo_hz for m in ms[2:]]) == pytest.approx(cfo_hz, abs=25.0)


def test_loses_lock_at_30_db_and_minus_5_khz(tx12, rng):
    # AERPAW's chain: the band-edge FLL's gain scales with the signal power, so at -30 dB it
    # cannot pull in 5 kHz and the Costas loop cannot hold the residual: the correlation smears.
    ms = AerpawReceiver().process(channel(tx12, rng, 30.0, -5000.0, 0.03))[2:]
    assert not any(m.locked for m in ms)
    assert np.median([m.power_db for m in ms]) < CLEAN_POWER_DB - 30 - 10
    assert 36.0 < np.median([m.quality_db for m in ms]) < 50.0


def test_noise_alone_is_not_locked(rng):
    # 40 periods of noise: false alarms of the 20 dB peak-to-noise rule are ~4095*exp(-33) per period.
    noise = (0.1 * (rng.standard_normal(40 * P) + 1j * rng.standard_normal(40 * P))).astype(np.complex64)
    ms = AerpawReceiver().process(noise)
    assert len(ms) == 40 and not any(m.locked for m in ms)
    q = np.array([m.quality_db for m in ms])
    assert 36.0 < np.median(q) < 50.0


@pytest.mark.parametrize("delay", [1, 5, 8, 13])
def test_integer_sample_delays_keep_power(tx12, rng, delay):
    # No timing recovery: the sum c[1]+c[2]+c[3] makes the level nearly independent of the
    # sampling phase (within 0.35 dB measured for every phase of the 16).
    ms = AerpawReceiver().process(channel(tx12[: 5 * P], rng, delay=delay))
    for m in ms[2:]:
        assert m.power_db == pytest.approx(CLEAN_POWER_DB, abs=0.4)
        assert m.locked


def periodic_waveform_at(t: np.ndarray, config: SounderConfig = SounderConfig(), up: int = 16) -> np.ndarray:
    """The steady-state (periodic, band-limited) TX waveform at arbitrary TX-sample times *t*.

    Exact band-limited interpolation by FFT to ``up`` times the rate, then cubic Lagrange on that
    grid: 1.6e-8 relative error against an exact FFT delay of the period.
    """
    wave = waveform_period(config).astype(np.complex128)
    p = wave.size
    spec = np.zeros(p * up, np.complex128)
    h = p // 2
    w = np.fft.fft(wave)
    spec[:h], spec[-h:] = w[:h], w[-h:]
    fine = np.fft.ifft(spec) * up
    u = np.asarray(t, np.float64) * up
    j = np.floor(u).astype(np.int64)
    m = u - j

    def g(k):
        return fine[(j + k) % fine.size]

    y = (-m * (m - 1) * (m - 2) / 6 * g(-1) + (m + 1) * (m - 1) * (m - 2) / 2 * g(0)
         - (m + 1) * m * (m - 2) / 2 * g(1) + (m + 1) * m * (m - 1) / 6 * g(2))
    return y.astype(np.complex64)


def _fftconv(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = a.size + b.size - 1
    nfft = 1 << (n - 1).bit_length()
    return np.fft.ifft(np.fft.fft(a, nfft) * np.fft.fft(b, nfft))[:n]


def loop_free_chain(x: np.ndarray, config: SounderConfig = SounderConfig(), gain_rx_db: float = 30.0):
    """AERPAW's RX blocks without the loops, in float64 numpy: rows of (power_db, quality_db, peak index)."""
    n = x.size
    u = np.concatenate([np.zeros(33), x.astype(np.complex128)])[:n]  # the FLL's history delay
    taps = rrc_taps(1.0, config.sample_rate_hz, config.chip_rate_hz, config.rolloff, config.ntaps)
    d = _fftconv(u, taps.astype(np.float64))[:n][config.sps - 1:: config.sps]
    chips = config.chips().astype(np.float64)
    c = _fftconv(d, chips[::-1])[: d.size]  # fft_filter_ccc with the reversed chips: causal
    rows = []
    for v in c[: (c.size // chips.size) * chips.size].reshape(-1, chips.size):
        arg = int(np.argmax(np.abs(v)))
        r = np.roll(v, 2 - arg)
        s3 = abs(r[1] + r[2] + r[3])
        rows.append((20 * np.log10(s3) - gain_rx_db, 20 * np.log10(s3) - 20 * np.log10(abs(np.mean(r[2000:3000]))), arg))
    return np.array(rows)


@pytest.mark.parametrize("delay", [0.25, 2.5, 4.75, 7.5, 11.25, 15.5])
def test_fractional_sample_delays_match_the_loop_free_model(delay):
    # A fractional delay (in 2 MS/s samples; 16 per chip) moves the fixed decimation phase off the
    # pulse centre. The loops stay at rest (real input), so the readings equal the numpy model's.
    x = periodic_waveform_at(np.arange(5 * P) - delay)
    ms = AerpawReceiver().process(x)
    ref = loop_free_chain(x)
    assert len(ms) == ref.shape[0] == 5
    for m, (p_db, q_db, _) in zip(ms[1:], ref[1:]):
        assert m.locked and abs(m.cfo_hz) < 1e-3
        assert m.power_db == pytest.approx(p_db, abs=2e-3)   # float32 chain vs float64 model
        assert m.quality_db == pytest.approx(q_db, abs=0.05)
        assert m.power_db == pytest.approx(CLEAN_POWER_DB, abs=0.06)  # the 3-chip sum: no loss


@pytest.mark.parametrize("ppm", [20.0, -20.0])
def test_sample_clock_offset_drifts_the_peak_without_loss(ppm):
    # The receiver's clock runs `ppm` fast: its sample n is the TX waveform at n / (1 + ppm*1e-6).
    # Over 14 periods (0.46 s) that slides the sampling instant by 18.3 samples (1.15 chips):
    # with no timing recovery the correlation peak walks one chip (later for +ppm), and the
    # level follows the loop-free model of the same IQ through every sampling phase.
    n_periods = 14
    x = periodic_waveform_at(np.arange(n_periods * P) / (1.0 + ppm * 1e-6))
    ms = AerpawReceiver().process(x)
    ref = loop_free_chain(x)
    assert len(ms) == ref.shape[0] == n_periods
    for m, (p_db, q_db, _) in zip(ms[1:], ref[1:]):
        assert m.locked
        assert m.power_db == pytest.approx(p_db, abs=2e-3)
        assert m.quality_db == pytest.approx(q_db, abs=0.05)
        assert m.power_db == pytest.approx(CLEAN_POWER_DB, abs=0.06)
    delays = np.array([m.delay_chips for m in ms[1:]])
    steps = np.diff(delays)
    assert set(steps) <= {0.0, np.sign(ppm)}  # monotone, one chip at a time
    assert delays[-1] - delays[0] == np.sign(ppm)  # 1.15 chips of drift: exactly one step


def test_return_cir(tx12):
    ms = AerpawReceiver(return_cir=True).process(tx12[: 3 * P])
    cir = ms[2].cir
    assert cir.dtype == np.complex64 and cir.shape == (4095,)
    assert int(np.argmax(np.abs(cir))) == 2
    assert 20 * np.log10(abs(cir[1] + cir[2] + cir[3])) - 30 == pytest.approx(ms[2].power_db, abs=1e-3)
    assert AerpawReceiver().process(tx12[:P])[0].cir is None


def test_gold_codes_are_told_apart(rng):
    x5 = Transmitter(SounderConfig(gold_index=5)).generate(4 * P)
    x9 = Transmitter(SounderConfig(gold_index=9)).generate(4 * P)
    both = channel(x5, rng, 0.0) + channel(x9, rng, 6.0)
    m5 = AerpawReceiver(SounderConfig(gold_index=5)).process(both)[2:]
    m9 = AerpawReceiver(SounderConfig(gold_index=9)).process(both)[2:]
    assert all(m.locked for m in m5 + m9)
    assert np.median([m.power_db for m in m5]) == pytest.approx(CLEAN_POWER_DB, abs=0.5)
    assert np.median([m.power_db for m in m9]) == pytest.approx(CLEAN_POWER_DB - 6, abs=0.5)
    alone = AerpawReceiver(SounderConfig(gold_index=9)).process(channel(x5, rng, 0.0))[2:]
    assert not any(m.locked for m in alone)


def test_receiver_facade_and_errors(tx12):
    rx = Receiver(mode="aerpaw", gain_rx_db=30.0)
    assert isinstance(rx.impl, AerpawReceiver) and rx.gain_rx_db == 30.0
    assert rx.process(tx12[: 2 * P])[1].power_db == pytest.approx(CLEAN_POWER_DB, abs=0.01)
    with pytest.raises(ConfigError, match="mode"):
        Receiver(mode="gnuradio")
    with pytest.raises(InputError, match="1-D"):
        rx.process(np.zeros((4, 2), np.complex64))
    with pytest.raises(InputError, match="complex"):
        rx.process(np.zeros(10, np.float32))
    with pytest.raises(ConfigError, match="chips"):
        AerpawReceiver(SounderConfig(pn_degree=10))
    with pytest.raises(ConfigError, match="gain_rx_db"):
        AerpawReceiver(gain_rx_db=float("nan"))
    assert rx.process(np.zeros(0, np.complex64)) == []


def test_receiver_facade_fast_mode_same_scale(tx12):
    from sounder.rx_fast import FastReceiver

    rx = Receiver(mode="fast", gain_rx_db=30.0)
    assert isinstance(rx.impl, FastReceiver)
    assert Receiver().mode == "fast"  # the default
    fast = [m for m in rx.process(tx12[: 8 * P]) if m.locked]
    assert fast, "the fast receiver never locked on the clean waveform"
    assert np.median([m.power_db for m in fast]) == pytest.approx(CLEAN_POWER_DB, abs=0.1)
