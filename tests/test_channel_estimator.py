"""The sounder-estimator model (channel.estimator): against a brute-force correlator, and chunking.

The reference builds the whole 4095-bin correlation vector of one period (the m-sequence's peak
and its -A/N sidelobes, white noise in every bin) and applies AERPAW's estimator to it: roll the
argmax to index 2, ``power = 20 log10|c1 + c2 + c3|``, ``quality = power - 20 log10|mean(c[2000:3000])|``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from channel import Link, Pose, load_profile
from channel.estimator import DRAWS_PER_PERIOD, MEAN_WINDOW, estimate

N_CHIPS = 4095
NOISE_BIN_DB = -30.0


def reference_estimator(signal_db: float, noise_bin_db: float, rng: np.random.Generator, n: int):
    """AERPAW's estimator on ``n`` simulated correlation vectors (plain numpy, one period at a time)."""
    amp = 10.0 ** (signal_db / 20.0) if np.isfinite(signal_db) else 0.0
    s2 = 10.0 ** (noise_bin_db / 10.0)
    power = np.empty(n)
    quality = np.empty(n)
    for i in range(n):
        c = np.full(N_CHIPS, -amp / N_CHIPS, dtype=complex)
        c[0] = amp
        c = c * np.exp(1j * rng.uniform(0.0, 2.0 * np.pi))
        c += np.sqrt(s2 / 2.0) * (rng.standard_normal(N_CHIPS) + 1j * rng.standard_normal(N_CHIPS))
        r = np.roll(c, 2 - int(np.argmax(np.abs(c))))
        power[i] = 20.0 * np.log10(abs(r[1] + r[2] + r[3]))
        quality[i] = power[i] - 20.0 * np.log10(abs(np.mean(r[2000:2000 + MEAN_WINDOW])))
    return power, quality


# no signal, noise-dominated, near the 55-dB lock threshold, locked, saturated
@pytest.mark.parametrize("signal_db", [-np.inf, -20.0, -12.0, 0.0, 20.0])
def test_estimate_matches_the_brute_force_correlator(signal_db):
    ref_p, ref_q = reference_estimator(signal_db, NOISE_BIN_DB, np.random.default_rng(11), 1500)
    p, q = estimate(np.full(20_000, signal_db), NOISE_BIN_DB, np.random.default_rng(12))
    # tolerance: two-sample KS distance < 0.08 (the 0.1 % critical value for 1500 vs 20000 draws
    # is 0.052; the model leaves out the peak's neighbours' -A/N sidelobes, 0.004 dB at 20 dB,
    # which is a KS distance of ~0.06 there since the noise spread is only ~0.1 dB); medians
    # within 0.3 dB
    assert stats.ks_2samp(ref_p, p).statistic < 0.08
    assert stats.ks_2samp(ref_q, q).statistic < 0.08
    assert np.median(p) == pytest.approx(np.median(ref_p), abs=0.3)
    assert np.median(q) == pytest.approx(np.median(ref_q), abs=0.3)


def test_estimate_in_chunks_equals_one_call():
    rng = np.random.default_rng(3)
    signal = rng.uniform(-40.0, 30.0, 2000)
    signal[rng.random(2000) < 0.1] = -np.inf
    noise = rng.uniform(-36.0, -24.0, 2000)
    p1, q1 = estimate(signal, noise, np.random.default_rng(9))
    gen = np.random.default_rng(9)
    cuts = np.sort(rng.choice(np.arange(1, 2000), 40, replace=False))
    parts = [estimate(s, n, gen) for s, n in zip(np.split(signal, cuts), np.split(noise, cuts))]
    assert np.array_equal(p1, np.concatenate([a for a, _ in parts]))
    assert np.array_equal(q1, np.concatenate([b for _, b in parts]))
    # a fixed number of draws per period: the generator ends in the same place
    assert gen.bit_generator.state == _advanced(9, 2000 * DRAWS_PER_PERIOD)


def _advanced(seed: int, normals: int) -> dict:
    g = np.random.default_rng(seed)
    g.standard_normal(normals)
    return g.bit_generator.state


class _ExtremeNormals:
    """A generator whose every normal is ``value`` (the tails no real draw reaches in a test)."""

    def __init__(self, value: float) -> None:
        self.value = value

    def standard_normal(self, size):
        return np.full(size, self.value)


@pytest.mark.parametrize("value", [-40.0, 0.0, 40.0])
def test_estimate_is_finite_in_the_tails(value):
    p, q = estimate(np.array([-np.inf, -30.0, 10.0]), NOISE_BIN_DB, _ExtremeNormals(value))
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(q))


def test_measure_many_in_chunks_equals_one_call():
    """A mission measures in batches of whatever size its clock delivers; the numbers must not
    depend on that (before, the estimator's draws were taken per call: up to 17 dB apart)."""
    prof = load_profile("testbed")
    rover = Pose(0.0, 0.0, 0.0, 1.5)
    n = 1500
    t = 0.0328 * np.arange(1, n + 1)
    track = {"t_s": t, "east_m": 40.0 + 6.0 * t, "north_m": 20.0 + 2.0 * np.sin(t), "up_m": np.full(n, 35.0),
             "ve_mps": np.full(n, 6.0), "yaw_deg": np.full(n, 70.0)}
    whole = Link(prof, rover, np.random.default_rng(21)).measure_many(track)
    link = Link(prof, rover, np.random.default_rng(21))
    cuts = [0, 1, 2, 9, 10, 300, 301, 777, 1200, n]
    parts = [link.measure_many({k: v[a:b] for k, v in track.items()}) for a, b in zip(cuts[:-1], cuts[1:])]
    for key in ("power_db", "quality_db", "locked", "signal_db", "dropped"):
        assert np.array_equal(whole[key], np.concatenate([m[key] for m in parts])), key
    # and one period at a time through measure(): the same draws (the geometry of one pose is
    # evaluated by scalar rather than vector arithmetic, which may differ in the last bit)
    link = Link(prof, rover, np.random.default_rng(21))
    singles = [link.measure(Pose(float(t[i]), float(track["east_m"][i]), float(track["north_m"][i]), 35.0,
                                 yaw_deg=70.0, ve_mps=6.0))["power_db"] for i in range(200)]
    np.testing.assert_allclose(singles, whole["power_db"][:200], rtol=0, atol=1e-9)
