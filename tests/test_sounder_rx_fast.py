"""The fast receiver on synthetic channels with known truth.

Every channel here is built from the transmitter's exact periodic waveform: a known attenuation,
carrier offset, band-limited fractional delay (a phase ramp on the periodic spectrum), sample-clock
offset (cubic-spline resampling, accurate to ~-60 dB at 16x oversampling) and AWGN at a known
Es/N0 (noise variance ``P_tx * sps / (Es/N0)`` per complex sample: Es/N0 is the SNR in a noise
bandwidth equal to the chip rate, the quantity ``snr_db`` estimates). Seeds are fixed.

Tolerances (stated per test): clean-channel power within 0.02 dB of AERPAW's 37.8 dB; carrier
within 1 Hz; delay within 0.01 chip; at low SNR the *median* over periods is compared, because a
single period's ``power_db`` carries the noise of the 3-lag sum by definition (its spread is
printed in the assertion message).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from sounder import Receiver, SounderConfig
from sounder.errors import ConfigError, InputError
from sounder.rx_fast import FastReceiver
from sounder.tx import Transmitter, waveform_period

CFG = SounderConfig()
P = CFG.period_samples
FS = CFG.sample_rate_hz
WAVE = waveform_period(CFG).astype(np.complex128)
P_TX = float(np.mean(np.abs(WAVE) ** 2))
CLEAN_DB = 37.8  # AERPAW's reading of the default waveform at gain_rx_db=30 (37.799 exactly)


# ---- channel helpers ---------------------------------------------------------------------------
def periodic(n_periods: int, delay_samples: float = 0.0) -> np.ndarray:
    x = np.tile(WAVE, n_periods)
    if delay_samples:
        k = np.fft.fftfreq(x.size)
        x = np.fft.ifft(np.fft.fft(x) * np.exp(-2j * np.pi * k * delay_samples))
    return x


def with_cfo(x: np.ndarray, cfo_hz: float, phase: float = 0.3) -> np.ndarray:
    return x * np.exp(1j * (2 * np.pi * cfo_hz * np.arange(x.size) / FS + phase))


def with_clock_offset(x: np.ndarray, ppm: float) -> np.ndarray:
    """The receiver's sample n sees the transmitter's time n * (1 + ppm*1e-6)."""
    n = np.arange(x.size)
    t = n * (1 + ppm * 1e-6)
    t = t[t <= x.size - 1]
    return CubicSpline(n, x.real)(t) + 1j * CubicSpline(n, x.imag)(t)


def with_noise(x: np.ndarray, esn0_db: float, rng: np.random.Generator) -> np.ndarray:
    sigma2 = P_TX * CFG.sps / 10 ** (esn0_db / 10)
    return x + np.sqrt(sigma2 / 2) * (rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size))


def noise_only(n_periods: int, rng: np.random.Generator, sigma: float = 0.05) -> np.ndarray:
    n = n_periods * P
    return (sigma * (rng.standard_normal(n) + 1j * rng.standard_normal(n))).astype(np.complex64)


def receive(x: np.ndarray, **options):
    rx = FastReceiver(CFG, **options)
    return rx, rx.process(np.asarray(x, dtype=np.complex64))


def locked(ms):
    return [m for m in ms if m.locked]


# ---- clean channel: the AERPAW scale -------------------------------------------------------------------
def test_clean_channel_reads_aerpaw_numbers():
    rx, ms = receive(Transmitter(CFG).generate(10 * P))
    assert len(ms) == 9 and all(m.locked for m in ms)
    for m in ms[1:]:  # period 0 holds the transmitter's start-up transient
        assert m.power_db == pytest.approx(CLEAN_DB, abs=0.02)
        assert m.quality_db == pytest.approx(72.2, abs=0.1)
        assert abs(m.cfo_hz) < 0.1 and m.snr_db > 40
        assert min(m.delay_chips, CFG.n_chips - m.delay_chips) < 1e-3
    assert [m.sample_index for m in ms] == [k * P for k in range(9)]
    assert [m.period for m in ms] == list(range(9))
    assert ms[3].t_s == pytest.approx(3 * P / FS)
    assert rx.acquisitions == 1 and rx.state == "track"


@pytest.mark.parametrize("attenuation_db", [0.0, 10.0, 30.0, 55.0])
def test_known_attenuation(attenuation_db):
    """An attenuation of A dB reads 37.8 - A (within 0.02 dB) on a noiseless channel."""
    _, ms = receive(periodic(6) * 10 ** (-attenuation_db / 20))
    assert all(m.locked for m in ms)
    np.testing.assert_allclose([m.power_db for m in ms], CLEAN_DB - attenuation_db, atol=0.02)


def test_gain_rx_shifts_power():
    _, ms = receive(periodic(4), gain_rx_db=20.0)
    assert ms[-1].power_db == pytest.approx(CLEAN_DB + 10.0, abs=0.02)


# ---- impairments -----------------------------------------------------------------------------------
@pytest.mark.parametrize("cfo_hz", [-10e3, -5e3, 3333.3, 10e3, 11.9e3])
def test_carrier_offset(cfo_hz):
    """+-10 kHz (and beyond) acquires within one sweep, CFO within 1 Hz, power within 0.02 dB."""
    rx, ms = receive(with_cfo(periodic(10), cfo_hz))
    good = locked(ms)
    assert ms.index(good[0]) <= 4 and len(good) >= len(ms) - 4
    assert all(m.locked for m in ms[ms.index(good[0]):])
    for m in good:
        assert m.cfo_hz == pytest.approx(cfo_hz, abs=1.0)
        assert m.power_db == pytest.approx(CLEAN_DB, abs=0.02)


@pytest.mark.parametrize("delay_samples", [0.37, 5.5, 8.0, 100.25, 30001.9])
def test_fractional_delay(delay_samples):
    """The fractional code phase is estimated within 0.01 chip; power stays within 0.02 dB."""
    _, ms = receive(periodic(6, delay_samples))
    assert all(m.locked for m in ms)
    expected = delay_samples / CFG.sps
    for m in ms[1:]:
        err = (m.delay_chips - expected + CFG.n_chips / 2) % CFG.n_chips - CFG.n_chips / 2
        assert abs(err) < 0.01
        assert m.power_db == pytest.approx(CLEAN_DB, abs=0.02)


@pytest.mark.parametrize("ppm", [-20.0, 20.0])
def test_sample_clock_offset(ppm):
    """+-20 ppm: stays locked, period spacing follows P/(1+ppm) (within 0.2 sample), power 0.02 dB."""
    _, ms = receive(with_clock_offset(periodic(16), ppm))
    assert all(m.locked for m in ms)
    spacing = np.diff([m.sample_index for m in ms])  # whole samples
    # the fractional code phase, unwrapped, drifts by exactly P/(1+ppm) - P samples per period
    delays = np.unwrap(np.array([m.delay_chips for m in ms]) * 2 * np.pi / CFG.n_chips) * CFG.n_chips / (2 * np.pi)
    slope = np.polyfit(np.arange(len(ms)), delays * CFG.sps, 1)[0]  # samples per period
    expected = P / (1 + ppm * 1e-6) - P
    assert slope == pytest.approx(expected, abs=0.2)
    assert abs(np.mean(spacing) - P / (1 + ppm * 1e-6)) < 1.0
    np.testing.assert_allclose([m.power_db for m in ms], CLEAN_DB, atol=0.02)


@pytest.mark.parametrize("esn0_db", [10.0, 0.0, -10.0, -20.0])
def test_awgn_snr_and_power(rng, esn0_db):
    """snr_db median within 0.5 dB of the true Es/N0 (1 dB at -20 dB); power median within 1 dB."""
    _, ms = receive(with_noise(with_cfo(periodic(16), -2500.0), esn0_db, rng))
    good = locked(ms)
    assert len(good) >= len(ms) - 4
    snr = np.median([m.snr_db for m in good])
    assert snr == pytest.approx(esn0_db, abs=0.5 if esn0_db > -15 else 1.0)
    power = [m.power_db for m in good]
    assert np.median(power) == pytest.approx(CLEAN_DB, abs=1.0), f"per-period spread {np.std(power):.2f} dB"


def test_low_snr_where_aerpaw_loses_lock(rng):
    """Es/N0 = -5 dB at -5 kHz: AERPAW's chain reads its noise floor, the fast receiver stays locked."""
    from sounder.rx_aerpaw import AerpawReceiver

    x = with_noise(with_cfo(periodic(14), -5e3), -5.0, rng).astype(np.complex64)
    aerpaw = AerpawReceiver(CFG).process(x)[4:]
    _, ms = receive(x)
    fast = ms[4:]
    assert sum(m.locked for m in aerpaw) <= len(aerpaw) // 2
    assert np.median([m.power_db for m in aerpaw]) < CLEAN_DB - 10  # lost: a floor, not the signal
    assert all(m.locked for m in fast)
    assert np.median([m.power_db for m in fast]) == pytest.approx(CLEAN_DB, abs=0.5)


def test_tracking_holds_below_the_acquisition_threshold(rng):
    """Acquired at -15 dB, then -25 dB (post-correlation SNR 11 dB): locked throughout, power within 1 dB."""
    x = with_cfo(periodic(30), 4e3)
    y = np.concatenate([with_noise(x[: 8 * P], -15.0, rng), with_noise(x[8 * P:], -25.0, rng)])
    _, ms = receive(y)
    late = [m for m in ms if m.sample_index > 9 * P]
    assert len(late) >= 18 and all(m.locked for m in late)
    assert np.median([m.power_db for m in late]) == pytest.approx(CLEAN_DB, abs=1.0)


# ---- detection and false alarms ---------------------------------------------------------------------
def test_no_false_lock_on_noise(rng):
    """60 periods of noise alone: no acquisition (pfa = 1e-3 per 4-period sweep: P(any) ~ 1.5 %)."""
    rx, ms = receive(noise_only(60, rng))
    assert rx.acquisitions == 0 and not any(m.locked for m in ms)
    assert all(np.isnan(m.snr_db) for m in ms)
    assert np.median([m.quality_db for m in ms]) < 50  # AERPAW's unlocked quality range (36-50)


def test_false_alarm_rate_follows_pfa(rng):
    """pfa = 0.3 per sweep: over 20 sweeps on noise, acquisitions stay within the binomial 99.9 % bound.

    Cells overlap (two chip phases, neighbouring lags), so the threshold ``ln(cells/pfa)`` is
    conservative: the rate must not exceed pfa, and must not be zero for a pfa this high.
    """
    rx, _ = receive(noise_only(80, rng), pfa=0.3, lost_after=1)
    sweeps = 80 / 4
    assert 1 <= rx.acquisitions <= sweeps * 0.3 + 3.1 * np.sqrt(sweeps * 0.3 * 0.7)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_detection_at_low_snr(seed):
    """Es/N0 = -20 dB (post-correlation 16 dB) at 8 kHz: acquired within two sweeps, then locked."""
    rng = np.random.default_rng(seed)
    _, ms = receive(with_noise(with_cfo(periodic(16), 8e3), -20.0, rng))
    first = next(i for i, m in enumerate(ms) if m.locked)
    assert first <= 8
    assert sum(m.locked for m in ms[first:]) >= len(ms[first:]) - 1


# ---- streaming, CIR, facade, errors --------------------------------------------------------------------
def test_chunked_equals_one_shot(rng):
    x = with_noise(with_cfo(periodic(9, 3.3), 1234.5), -8.0, rng).astype(np.complex64)
    _, whole = receive(x)
    rx = FastReceiver(CFG)
    parts = []
    sizes = [1, 7, 4096, 100_000, 65_519, 3, 250_000]
    pos = 0
    k = 0
    while pos < x.size:
        n = sizes[k % len(sizes)]
        parts += rx.process(x[pos: pos + n])
        pos += n
        k += 1
    assert [m.to_dict() for m in parts] == [m.to_dict() for m in whole]


def test_return_cir():
    rx, ms = receive(with_cfo(periodic(4, 40.0), 500.0), return_cir=True)
    m = ms[-1]
    assert m.cir is not None and m.cir.shape == (CFG.n_chips,) and m.cir.dtype == np.complex64
    assert int(np.argmax(np.abs(m.cir))) == 2
    assert 20 * np.log10(abs(m.cir[1] + m.cir[2] + m.cir[3])) - 30 == pytest.approx(m.power_db, abs=0.01)
    assert 20 * np.log10(abs(m.cir[1] + m.cir[2] + m.cir[3]) / abs(m.cir[2000:3000].mean())) \
        == pytest.approx(m.quality_db, abs=0.01)
    _, noise = receive(noise_only(3, np.random.default_rng(0)), return_cir=True)
    assert noise[0].cir is not None and int(np.argmax(np.abs(noise[0].cir))) == 2


def test_receiver_facade_fast_mode():
    x = periodic(4).astype(np.complex64)
    a = Receiver(CFG, mode="fast").process(x)
    b = FastReceiver(CFG).process(x)
    assert [m.to_dict() for m in a] == [m.to_dict() for m in b]


def test_nan_burst_is_reported_and_survived():
    x = periodic(12).astype(np.complex64)
    x[4 * P + 100: 4 * P + 200] = np.nan
    rx, ms = receive(x)
    bad = [m for m in ms if np.isnan(m.power_db)]
    assert 1 <= len(bad) <= 2 and rx.invalid_periods == len(bad)
    assert all(m.locked for m in ms[-4:])


def test_input_errors():
    rx = FastReceiver(CFG)
    with pytest.raises(InputError):
        rx.process(np.zeros((4, 2), dtype=np.complex64))
    with pytest.raises(InputError):
        rx.process(np.zeros(16, dtype=np.float32))
    assert rx.process(np.zeros(0, dtype=np.complex64)) == []


@pytest.mark.parametrize("options", [{"max_cfo_hz": -1.0}, {"search_chunks": 0}, {"pfa": 0.0},
                                     {"lost_after": 0}, {"fll_gain": 2.0}, {"gain_rx_db": float("nan")}])
def test_bad_options(options):
    with pytest.raises(ConfigError):
        FastReceiver(CFG, **options)


def test_sps_must_be_a_multiple_of_four():
    with pytest.raises(ConfigError):
        FastReceiver(SounderConfig(sps=10))
