"""``[receiver] off_lock = "decorrelate"``: what the peak loses off lock stays in the period as noise.

The real flights' lost rows read higher the stronger the signal around them (a strong signal off
lock reads ~30-37 dB under its locked level); an off-lock period that simply loses its peak
reads the noise floor whatever the signal. Checked here: the kernel against its numpy
reference, the IQ paths against each other and chunked against one-shot, and the two fidelities
against each other on periods that are all off lock.
"""

from __future__ import annotations

import numpy as np
import pytest

from channel import Link, Pose, load_profile
from channel._kernels import decorrelated_sigma_kernel
from channel.estimator import REF_POWER_DB, decorrelated_bin_db, iq_noise_to_bin_db, waveform_power_db
from tests.test_channel_fidelity import _aerpaw_reading  # AERPAW's estimator on a correlation vector

sounder = pytest.importorskip("sounder")

ROVER = Pose(0.0, 0.0, 0.0, 1.5)


def _decorrelating(**receiver):
    return load_profile("testbed").replace(receiver={"off_lock": "decorrelate", **receiver})


def _sigma_reference(x, grid_step, spread, sigma):
    out = sigma.copy()
    for s in range(sigma.size):
        seg = x[s * grid_step:min((s + 1) * grid_step, x.size)]
        if spread[s] > 0.0 and seg.size:
            out[s] = np.sqrt(sigma[s] ** 2 + 0.5 * spread[s] * np.mean(np.abs(seg.astype(np.complex128)) ** 2))
    return out


@pytest.mark.parametrize("n,grid_step", [(1, 256), (255, 256), (256, 256), (1000, 64), (70_001, 256)])
def test_decorrelated_sigma_kernel_equals_numpy(rng, n, grid_step):
    """Random samples and spreads (a third of them 0), a partial last segment: within 1e-12."""
    x = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
    n_seg = -(-n // grid_step)
    spread = np.where(rng.random(n_seg) < 1 / 3, 0.0, rng.exponential(1.0, n_seg))
    sigma = rng.uniform(0.0, 0.2, n_seg)
    want = _sigma_reference(x, grid_step, spread, sigma)
    got = sigma.copy()
    decorrelated_sigma_kernel(x, grid_step, spread, got)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


def test_decorrelated_bin_is_the_waveform_power_as_noise():
    """``decorrelated_bin_db`` is the IQ-noise conversion of the waveform's own power at the gain
    that makes the peak read ``signal_db`` (48.2 dB under the peak for the default waveform)."""
    assert float(decorrelated_bin_db(REF_POWER_DB)) == pytest.approx(float(iq_noise_to_bin_db(waveform_power_db())))
    assert float(decorrelated_bin_db(0.0)) == pytest.approx(-48.16, abs=0.05)


def _pose(t):
    return Pose(t, 20.0 + 8.0 * t, 10.0 + 2.0 * t, 30.0 + 5.0 * t, 2.0, -3.0, (45.0 + 90.0 * t) % 360.0, 8.0, 2.0, 5.0)


def test_iq_kernel_path_equals_numpy_path_decorrelating():
    """Kernel and numpy paths, uneven chunks, the loss of lock frequent (level near the signal):
    the gain grids' spread and the outputs agree (1e-9 relative; 1e-6 of full scale)."""
    prof = _decorrelating(track_level_db=18.0, track_hold_s=0.05)
    rng = np.random.default_rng(11)
    x = (0.3 * (rng.standard_normal(300_000) + 1j * rng.standard_normal(300_000))).astype(np.complex64)
    fast, slow = (Link(prof, ROVER, np.random.default_rng(2)) for _ in range(2))
    slow.use_kernels = False
    g_fast, g_slow = (Link(prof, ROVER, np.random.default_rng(4)) for _ in range(2))
    g_slow.use_kernels = False
    outs, spread_seen = {id(fast): [], id(slow): []}, 0.0
    t = 0
    for cut in (1, 4097, 16384, 16385, 82000, 150_000, 300_000):
        for link in (fast, slow):
            outs[id(link)].append(link.apply_iq(x[t:cut], _pose(t / 2e6), _pose(cut / 2e6)))
        a, b = g_fast.iq_gains(cut - t, _pose(t / 2e6), _pose(cut / 2e6)), g_slow.iq_gains(cut - t, _pose(t / 2e6),
                                                                                           _pose(cut / 2e6))
        np.testing.assert_allclose(a["spread"], b["spread"], rtol=1e-9, atol=1e-12 * max(b["spread"].max(), 1e-30))
        spread_seen = max(spread_seen, float(b["spread"].max()))
        t = cut
    assert spread_seen > 0.0  # the periods off lock did spread energy
    got, want = np.concatenate(outs[id(fast)]), np.concatenate(outs[id(slow)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 * np.abs(want).max())


def test_iq_chunked_equals_one_shot_decorrelating():
    """Chunk edges on the gain grid: chunked output equals one call (1e-6 of full scale)."""
    prof = _decorrelating(track_level_db=18.0, track_hold_s=0.05)
    rng = np.random.default_rng(9)
    x = (0.3 * (rng.standard_normal(4 * 65536) + 1j * rng.standard_normal(4 * 65536))).astype(np.complex64)
    start = Pose(0.0, 50.0, 0.0, 30.0, ve_mps=8.0)
    one = Link(prof, ROVER, np.random.default_rng(1)).apply_iq(x, start, start.at(x.size / 2e6))
    link = Link(prof, ROVER, np.random.default_rng(1))
    parts, t = [], 0
    for cut in (65536, 2 * 65536, 3 * 65536, 4 * 65536):
        parts.append(link.apply_iq(x[t:cut], start.at(t / 2e6), start.at(cut / 2e6)))
        t = cut
    np.testing.assert_allclose(np.concatenate(parts), one, atol=1e-6 * np.abs(one).max() + 1e-9)


@pytest.mark.parametrize("off_lock,tol_db", [("decorrelate", 1.2), ("attenuate", 2.5)])
def test_off_lock_strong_signal_reads_alike_in_both_fidelities(off_lock, tol_db):
    """Every period off lock with a deep loss (``track_level_db = 200``, loss uniform to 200 dB),
    a strong signal (~20 dB) 40 m from the rover, three realisations of 120 periods pooled: IQ
    through the fast receiver (its correlation vector read by AERPAW's formulas) and the
    measurement model agree on the median power. Tolerances from 8 single realisations
    (measured): decorrelating, IQ minus model -0.05 dB mean, sd 0.63 dB; attenuating, +0.22 dB,
    sd 1.32 dB (the median of a mix of noise-floor and attenuated readings); pooled three, the
    tolerance is about 3 sd. Decorrelating, a strong signal off lock reads ~37 dB under its peak,
    as the real flights' lost rows do (30-37 dB where the signal around them is strong);
    attenuating, it reads the noise floor, ~50 dB under."""
    prof = load_profile("testbed").replace(receiver={"off_lock": off_lock, "track_level_db": 200.0,
                                                     "track_hold_s": 0.0, "track_depth_db": 200.0,
                                                     "overhead_elevation_deg": (), "overhead_unlock": ()},
                                           dropout={"rate_hz": 0.0, "rate_per_mps": 0.0})
    cfg = sounder.SounderConfig()
    poses = [Pose((k + 1) * cfg.period_s, 30.0 + 1.0 * (k + 1) * cfg.period_s, 20.0, 30.0, 0.0, 0.0, 90.0, 1.0)
             for k in range(120)]
    p_iq, p_m, q_m, under = [], [], [], []
    for seed in (5, 6, 7):
        m = Link(prof, ROVER, np.random.default_rng(seed)).measure_many(poses)
        link = Link(prof, ROVER, np.random.default_rng(seed))
        tx, rx = sounder.Transmitter(cfg), sounder.Receiver(mode="fast", return_cir=True)
        blocks, start = [], Pose(0.0, 30.0, 20.0, 30.0, 0.0, 0.0, 90.0, 1.0)
        for pose in poses:
            blocks.append(link.apply_iq(tx.generate(cfg.period_samples), start, pose))
            start = pose
        p_iq.append([_aerpaw_reading(g.cir)[0] for g in rx.process(np.concatenate(blocks))[2:]])
        p_m.append(m["power_db"][2:])
        q_m.append(m["quality_db"][2:])
        under.append(np.median(m["signal_db"]) - np.median(m["power_db"][2:]))
    p_iq, p_m, q_m = (np.concatenate(v) for v in (p_iq, p_m, q_m))
    assert abs(np.median(p_iq) - np.median(p_m)) < tol_db, (np.median(p_iq), np.median(p_m))
    assert np.mean(q_m < 55.0) > 0.6  # off lock, mostly deep: mostly lost
    # measured under the peak, seeds 5-7: decorrelating 37.0 / 36.9 / 37.5 dB, attenuating 50.2 /
    # 47.5 / 52.3 dB (the floor)
    for under_peak_db in under:
        assert (33.0 < under_peak_db < 45.0) if off_lock == "decorrelate" else (under_peak_db > 45.0), under_peak_db
