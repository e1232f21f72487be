"""channel/_kernels.py against plain-numpy references: random, edge and chunked inputs."""

from __future__ import annotations

import numpy as np
import pytest

from channel import _kernels as K

GOLD = 0x9E3779B97F4A7C15
M1, M2 = 0xBF58476D1CE4E5B9, 0x94D049BB133111EB


def ref_mix(z: np.ndarray) -> np.ndarray:
    z = z.astype(np.uint64)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(M1)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(M2)
    return z ^ (z >> np.uint64(31))


def ref_normal(z: np.ndarray) -> np.ndarray:
    """Irwin-Hall sum of the low four bytes, scaled to unit variance."""
    b = [(z >> np.uint64(8 * k)) & np.uint64(0xFF) for k in range(4)]
    s = (b[0] + b[1] + b[2] + b[3]).astype(np.float64)
    return (s - 510.0) / np.sqrt(4.0 * (256.0 ** 2 - 1.0) / 12.0)


def ref_noise(seed: int, counter0: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    idx = np.arange(counter0 + 1, counter0 + n + 1, dtype=np.uint64)
    z = ref_mix(np.uint64(seed) + idx * np.uint64(GOLD))  # array arithmetic wraps modulo 2**64, like the kernel
    return ref_normal(z), ref_normal(z >> np.uint64(32))


def ref_history(x, ring, counter0):
    """Input sample ``s`` of the block as a function (``s < 0``: the ring's, zero before the stream)."""
    xx = x.astype(np.complex128)
    rr = ring.astype(np.complex128)

    def sample(s):
        s = np.asarray(s, dtype=np.int64)
        t = counter0 + s
        hist = np.where(t >= 0, rr[np.maximum(t, 0) % rr.size], 0.0)
        return np.where(s >= 0, xx[np.clip(s, 0, max(xx.size - 1, 0))] if xx.size else 0.0, hist)
    return sample


def ref_apply(x, state, gre, gim, step, dmu, dphase, sigma, seed, counter0, clip, ring=None):
    """The obvious per-sample formula of the kernel, vectorised (``ring`` of two: the fractional
    delay alone; updated in place as the kernel's)."""
    ring = np.zeros(2, np.complex64) if ring is None else ring
    if np.ndim(sigma) == 0:
        sigma = np.full(max(gre.size - 1, 1), float(sigma))
    n = x.size
    i = np.arange(n)
    wrap = ring.size - 2.0 if ring.size > 2 else 1.0
    d = (state[0] + i * dmu) % wrap
    whole = np.floor(d).astype(np.int64)
    mu = d - whole
    sample = ref_history(x, ring, counter0)
    y = (1.0 - mu) * sample(i - whole) + mu * sample(i - whole - 1)
    k = i // step
    frac = (i - k * step) / step
    g = (gre[k] + 1j * gim[k]) + frac * ((gre[k + 1] + 1j * gim[k + 1]) - (gre[k] + 1j * gim[k]))
    y = y * g * np.exp(1j * (state[1] + i * dphase))
    sig = np.asarray(sigma, dtype=np.float64)[k]
    if np.any(sig > 0):
        nr, ni = ref_noise(seed, counter0, n)
        y = y + sig * (nr + 1j * ni)
    if clip > 0:
        y = np.clip(y.real, -clip, clip) + 1j * np.clip(y.imag, -clip, clip)
    # as many as the next block can reach back: floor(delay) + 2 while it grows, all while it falls
    end = (state[0] + n * dmu) % wrap
    reach = ring.size if dmu < 0 else int(end) + 3
    for j in range(max(0, n - min(ring.size, reach)), n):
        ring[(counter0 + j) % ring.size] = x[j]
    return y.astype(np.complex64)


def run_kernel(x, state, gre, gim, step, dmu, dphase, sigma, seed, counter0, clip, ring=None):
    ring = np.zeros(2, np.complex64) if ring is None else ring
    out = np.empty_like(x)
    if np.ndim(sigma) == 0:
        sigma = np.full(max(gre.size - 1, 1), float(sigma))
    K.apply_channel_kernel(x, out, state, ring, gre, gim, step, dmu, dphase, sigma, np.uint64(seed),
                           np.uint64(counter0), clip)
    return out


def random_case(rng, n, step=64):
    x = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
    k = -(-n // step) + 2
    gre, gim = rng.standard_normal(k), rng.standard_normal(k)
    return x, gre, gim


def test_noise_generator_matches_reference_and_is_normal():
    n = 200_000
    nr, ni = ref_noise(12345, 7, n)
    for j in (0, 1, n - 1):
        a, b = K.splitmix64_normal_pair(np.uint64(12345), np.uint64(7 + j))
        assert a == pytest.approx(nr[j], abs=1e-12) and b == pytest.approx(ni[j], abs=1e-12)  # fastmath may reassociate
    # unit variance, zero mean, uncorrelated I/Q: 5-sigma tolerances for n = 2e5
    tol = 5 / np.sqrt(n)
    assert abs(nr.mean()) < tol and abs(ni.mean()) < tol
    assert abs(nr.var() - 1) < 5 * np.sqrt(2 / n) * 1.0
    assert abs(np.mean(nr * ni)) < tol
    assert abs(np.corrcoef(nr[1:], nr[:-1])[0, 1]) < tol


@pytest.mark.parametrize("ring_size", [2, 1024])
@pytest.mark.parametrize("n", [1, 5, 63, 64, 65, 1000, 4097])
def test_kernel_equals_reference_random(rng, n, ring_size):
    x, gre, gim = random_case(rng, n)
    state = np.array([0.3, 1.1])
    ring = (rng.standard_normal(ring_size) + 1j * rng.standard_normal(ring_size)).astype(np.complex64)
    ring_ref = ring.copy()
    # the delay's whole part steps every 435 samples; mu never lands on a step exactly
    args = (gre, gim, 64, 2.3e-3, 0.01, 0.05, 99, 1234, 0.0)
    want = ref_apply(x, state.copy(), *args, ring=ring_ref)
    got = run_kernel(x, state, *args, ring=ring)
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-5 * max(1.0, np.abs(want).max()))
    np.testing.assert_array_equal(ring, ring_ref)
    assert 0.0 <= state[0] < (1.0 if ring_size == 2 else ring_size - 2)
    assert state[0] == pytest.approx((0.3 + n * 2.3e-3) % (1.0 if ring_size == 2 else ring_size - 2.0))


def test_kernel_edges_zero_length_clip_and_wraps(rng):
    x, gre, gim = random_case(rng, 0)
    state = np.zeros(2)
    assert run_kernel(x, state, gre, gim, 64, 0.0, 0.0, 0.0, 1, 0, 0.0).size == 0
    # clipping bounds every rail; negative clock offset wraps mu from below
    x, gre, gim = random_case(rng, 3000)
    state = np.zeros(2)
    args = (gre * 10, gim * 10, 64, -3.1e-3, -0.2, 0.0, 5, 0, 0.5)
    want = ref_apply(x, state.copy(), *args)
    got = run_kernel(x, state, *args)
    assert np.abs(got.real).max() <= 0.5 and np.abs(got.imag).max() <= 0.5
    np.testing.assert_allclose(got, want, atol=2e-5 * 10)


def test_kernel_propagates_nan(rng):
    x, gre, gim = random_case(rng, 200)
    x[100] = np.nan
    got = run_kernel(x, np.zeros(2), gre, gim, 64, 0.0, 0.0, 0.0, 1, 0, 0.0)
    assert np.isnan(got[100]) and np.isfinite(got[99])


@pytest.mark.parametrize("ring_size, dmu", [(2, 1e-3), (2, 0.2937), (256, 1e-3), (256, -7e-3), (64, 0.05)])
@pytest.mark.parametrize("cuts", [[64 * 3, 64 * 10], [1, 2, 64 * 7], [500, 777]])
def test_kernel_chunked_equals_one_shot(rng, cuts, ring_size, dmu):
    """Chunks carry the delay and the ring: one-shot output, bit for bit up to float rounding,
    across whole-delay steps, reads of earlier chunks and (ring 64 at 0.05/sample) wraps."""
    n = 64 * 20
    x, gre, gim = random_case(rng, n)
    state = np.array([0.1, 0.0])
    dphase, sigma, seed, clip = 0.003, 0.1, 42, 0.0
    # a per-sample gain grid (step 1) makes any chunk boundary a grid point
    rows = np.interp(np.arange(n + 1), np.arange(gre.size) * 64, gre)
    rows_i = np.interp(np.arange(n + 1), np.arange(gim.size) * 64, gim)
    ring = np.zeros(ring_size, np.complex64)
    one = run_kernel(x, state.copy(), rows, rows_i, 1, dmu, dphase, sigma, seed, 0, clip, ring=ring.copy())
    want = ref_apply(x, state.copy(), rows, rows_i, 1, dmu, dphase, sigma, seed, 0, clip, ring=ring.copy())
    np.testing.assert_allclose(one, want, atol=2e-5 * max(1.0, np.abs(want).max()))
    st = state.copy()
    parts, start = [], 0
    for stop in cuts + [n]:
        parts.append(run_kernel(x[start:stop], st, rows[start:stop + 1], rows_i[start:stop + 1], 1, dmu, dphase,
                                sigma, seed, start, clip, ring=ring))
        start = stop
    np.testing.assert_allclose(np.concatenate(parts), one, atol=1e-5)


def _lag_samples(y, x, centre, half=2048, max_lag=64):
    """The lag of ``y`` behind ``x`` around sample ``centre`` (cross-correlation peak, parabolic)."""
    seg = slice(centre - half, centre + half)
    lags = np.arange(-max_lag, max_lag + 1)
    c = np.array([np.abs(np.vdot(x[centre - half - k:centre + half - k], y[seg])) for k in lags])
    j = int(np.argmax(c))
    a, b, e = c[j - 1], c[j], c[j + 1]
    return lags[j] + 0.5 * (a - e) / (a - 2 * b + e)


def _smooth_noise(rng, n):
    """Complex noise low-passed to a quarter of the band (linear interpolation is then near exact)."""
    from scipy.signal import firwin, lfilter
    w = rng.standard_normal(n + 256) + 1j * rng.standard_normal(n + 256)
    return lfilter(firwin(129, 0.25), 1.0, w)[256:].astype(np.complex64)


def test_sample_clock_delay_accumulates(rng):
    """A sample-clock offset drifts the stream: the lag grows as i * dmu (tolerance 0.05 samples)
    past whole samples, processed in blocks; a two-sample ring keeps the old sawtooth under one."""
    n, dmu, block = 120_000, 2.5e-4, 16_384
    x = _smooth_noise(rng, n)
    ones = np.ones(n // 64 + 2)
    zero = np.zeros_like(ones)

    def run(ring_size):
        st, ring, out = np.zeros(2), np.zeros(ring_size, np.complex64), np.empty(n, np.complex64)
        for a in range(0, n, block):
            b = min(a + block, n)
            k = a // 64
            out[a:b] = run_kernel(x[a:b], st, ones[k:], zero[k:], 64, dmu, 0.0, 0.0, 1, a, 0.0, ring=ring)
        return out

    drifted, sawtooth = run(1 << 12), run(2)
    for centre in (10_000, 40_000, 70_000, 100_000):
        assert _lag_samples(drifted, x, centre) == pytest.approx(centre * dmu, abs=0.05)
        assert -0.05 <= _lag_samples(sawtooth, x, centre) <= 1.05
    assert centre * dmu > 20  # the test looks past the one-sample sawtooth


def test_negative_sample_clock_offset_starts_at_the_wrap(rng):
    """A negative offset started just under the wrap (as ``Link`` starts one) has ring.size - 2
    samples of latency (zeros before the stream); the lag then falls at |dmu| and wraps back up
    every (ring.size - 2) / |dmu| samples."""
    n, dmu, size = 400_000, -2e-4, 64
    wrap = size - 2.0
    x = _smooth_noise(rng, n)
    ones = np.ones(n // 64 + 2)
    ring = np.zeros(size, np.complex64)
    state = np.array([wrap + dmu, 0.0])
    y = run_kernel(x, state, ones, np.zeros_like(ones), 64, dmu, 0.0, 0.0, 1, 0, 0.0, ring=ring)
    assert np.all(y[:size - 4] == 0) and y[size] != 0  # sample i reads x[i - floor(wrap - (i + 1) |dmu|)]
    for centre in (100_000, 250_000, 330_000):  # the last one past the wrap at 310,000
        want = (wrap + (centre + 1) * dmu) % wrap
        assert _lag_samples(y, x, centre, half=1024, max_lag=int(wrap)) == pytest.approx(want, abs=0.05)


def ref_compose(amp_db, los_cycles, idx, f_idx, f_cycles, cos_angles, phases, los_amp, diffuse_amp):
    """The gain grid of compose_gain_kernel, the obvious way (numpy interp of the fading)."""
    g = 10.0 ** (amp_db / 20.0) * np.exp(2j * np.pi * los_cycles)
    if f_idx.size:
        arg = 2.0 * np.pi * f_cycles[:, None] * cos_angles[None, :] + phases[None, :]
        h = los_amp + diffuse_amp * np.exp(1j * arg).sum(axis=1)
        if f_idx.size == 1:
            hh = np.full(idx.size, h[0])
        else:
            hh = np.interp(idx, f_idx, h.real) + 1j * np.interp(idx, f_idx, h.imag)
        g = g * hh
    return g


@pytest.mark.parametrize("n_points,n_fading", [(257, 65), (2, 2), (1, 1), (65, 0), (300, 3)])
def test_compose_gain_kernel_equals_reference(rng, n_points, n_fading):
    """Random gains, phases and scatterers; edge cases: one point, no fading, a single fading node
    (tolerance 1e-9 relative: only the summation order differs)."""
    n = 256 * max(n_points - 1, 1)
    idx = np.minimum(np.arange(n_points) * 256, n).astype(np.float64)
    amp = rng.uniform(-80.0, 20.0, n_points)
    los = np.cumsum(rng.uniform(0.0, 0.3, n_points)) + 5.0
    f_idx = (np.linspace(0.0, float(n), n_fading) if n_fading > 1 else np.zeros(n_fading))
    f_cyc = np.sort(rng.uniform(0.0, 40.0, n_fading))
    cos_a, ph = np.cos(rng.uniform(0, 2 * np.pi, 16)), rng.uniform(0, 2 * np.pi, 16)
    re, im = np.empty(n_points), np.empty(n_points)
    K.compose_gain_kernel(amp, los, idx, f_idx, f_cyc, cos_a, ph, 0.95, 0.08, re, im)
    want = ref_compose(amp, los, idx, f_idx, f_cyc, cos_a, ph, 0.95, 0.08)
    np.testing.assert_allclose(re + 1j * im, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())


# ---- apply_iq's gain-grid generation: the kernels against Link's plain-numpy path ----------------
from channel import Link, Pose, load_profile

_TX = Pose(0.0, 3.0, -4.0, 1.5, ve_mps=0.3, vn_mps=-0.2)


def _variants():
    tb = load_profile("testbed")
    return {
        "testbed": tb,
        "free": load_profile("free"),
        "twin2023": load_profile("twin2023"),
        "dipole-no-attitude": tb.replace(antenna={"tx_pattern": "dipole", "rx_pattern": "isotropic",
                                                   "attitude": False, "tx_axis": "up", "rx_axis": "down",
                                                   "airframe_azimuth_deg": (), "airframe_azimuth_low_db": (),
                                                   "airframe_azimuth_high_db": ()}),
        "horizontal-no-shadow": tb.replace(ground={"polarization": "horizontal", "ground_up_m": -0.5},
                                           shadowing={"sigma_db": 0.0},
                                           link={"excess_distance_m": (), "excess_loss_db": (),
                                                 "distance_exponent": 2.3}),
    }


def _random_pose(rng, t):
    return Pose(t, *rng.uniform(-150.0, 150.0, 2), rng.uniform(-2.0, 120.0), *rng.uniform(-25.0, 25.0, 2),
                rng.uniform(0.0, 360.0), *rng.uniform(-12.0, 12.0, 3))


def _numpy_rows(link, tt, t0, t1, start, end):
    return link._node_values(link._interpolated(tt, t0, t1, start, end))


@pytest.mark.parametrize("name", list(_variants()))
def test_large_scale_kernel_equals_numpy_path_random(rng, name):
    """Random poses and attitudes, nodes inside and outside the block (dead reckoning): the
    kernel's rows equal the numpy path's within 1e-9 (dB, Hz, m/s, deg/s; only rounding)."""
    prof = _variants()[name]
    ker, ref = Link(prof, _TX, np.random.default_rng(3)), Link(prof, _TX, np.random.default_rng(3))
    t = 0.0
    for _ in range(12):
        t0, t1 = t, t + rng.uniform(0.001, 0.2)
        start, end = _random_pose(rng, t0), _random_pose(rng, t1)
        tt = np.sort(rng.uniform(t0 - 0.05, t1 + 0.05, int(rng.integers(1, 12))))
        tt = np.maximum(tt, t + 1e-6)  # times do not decrease across calls (the turn-rate state)
        got = ker._node_rows(tt, t0, t1, start, end)
        want = _numpy_rows(ref, tt, t0, t1, start, end)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
        t = float(tt[-1])


def test_large_scale_kernel_edges(rng):
    """One node, a zero-length block, the UAV 1 mm off the vertical of the rover, below the
    ground and 1 cm from the rover (the floors of distance, height and norm), attitude at +-90
    degrees. Exactly overhead the body azimuth of the rover is undefined (the sign of a zero
    decides it, and the kernels' fastmath ignores signed zeros), so there only the columns
    other than the gain must agree."""
    prof = load_profile("testbed")
    above = Pose(0.0, 3.0, -4.0, 40.0, 0.0, 0.0, 0.0)
    got = Link(prof, _TX, np.random.default_rng(4))._node_rows(np.array([0.0]), 0.0, 0.0, above, above)
    want = _numpy_rows(Link(prof, _TX, np.random.default_rng(4)), np.array([0.0]), 0.0, 0.0, above, above)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got[:, 1:], want[:, 1:], rtol=1e-9, atol=1e-9)
    cases = [Pose(0.0, 3.001, -4.0, 40.0, 0.0, 0.0, 0.0),          # next to overhead
             Pose(0.0, 3.01, -4.0, 1.5, 0.0, 0.0, 0.0),            # 1 cm from the rover
             Pose(0.0, 80.0, 10.0, -3.0, 90.0, -90.0, 359.9),      # below the ground, extreme attitude
             Pose(0.0, 1e4, -2e4, 60.0, 10.0, 5.0, 180.0, 20.0)]   # far away
    for pose in cases:
        ker, ref = Link(prof, _TX, np.random.default_rng(4)), Link(prof, _TX, np.random.default_rng(4))
        for tt in (np.array([0.0]), np.array([0.0, 0.0])):
            got = ker._node_rows(tt, 0.0, 0.0, pose, pose)
            want = _numpy_rows(ref, tt, 0.0, 0.0, pose, pose)
            assert np.isfinite(got).all()
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_large_scale_kernel_chunked_equals_one_shot(rng):
    """Nodes evaluated in several calls equal one call (the turn rate carries the last yaw)."""
    prof = load_profile("testbed")
    start, end = _random_pose(rng, 0.0), _random_pose(rng, 1.0)
    tt = np.sort(rng.uniform(0.0, 1.0, 40))
    one = Link(prof, _TX, np.random.default_rng(5))._node_rows(tt, 0.0, 1.0, start, end)
    link = Link(prof, _TX, np.random.default_rng(5))
    parts = [link._node_rows(tt[a:b], 0.0, 1.0, start, end) for a, b in ((0, 1), (1, 17), (17, 18), (18, 40))]
    np.testing.assert_array_equal(np.concatenate(parts), one)


def ref_noise_sigma(counter0, n_seg, step, fs, period_s, jitter, noise_db):
    first = float(counter0) + np.arange(n_seg) * step
    jit = jitter[np.floor(first / fs / period_s).astype(np.int64) % jitter.size] if jitter.size else 0.0
    return np.sqrt(10.0 ** ((noise_db + jit) / 10.0) / 2.0)


@pytest.mark.parametrize("n_seg,table", [(257, 64), (1, 64), (0, 8), (300, 0), (1000, 3)])
def test_noise_sigma_kernel_equals_reference(rng, n_seg, table):
    """Random stream positions (the jitter table wraps), no jitter, zero and one segment."""
    jitter = rng.normal(0.0, 6.0, table)
    for counter0 in (0, int(rng.integers(0, 2 ** 40)), 65519):
        out = np.empty(n_seg)
        K.noise_sigma_kernel(float(counter0), 256, 2e6, 0.03276, jitter, -95.0, out)
        np.testing.assert_allclose(out, ref_noise_sigma(counter0, n_seg, 256, 2e6, 0.03276, jitter, -95.0),
                                   rtol=1e-12)


def _gain_pair(prof, geometry_step_s=0.0, seed=6):
    a = Link(prof, _TX, np.random.default_rng(seed), geometry_step_s=geometry_step_s)
    b = Link(prof, _TX, np.random.default_rng(seed), geometry_step_s=geometry_step_s)
    b.use_kernels = False
    return a, b


@pytest.mark.parametrize("name", ["testbed", "free", "horizontal-no-shadow"])
@pytest.mark.parametrize("geometry_step_s", [0.0, 0.1])
def test_iq_grid_kernels_equal_numpy_path(rng, name, geometry_step_s):
    """iq_grid_kernel + iq_finish_kernel against ``Link._iq_gains_numpy`` over random block
    lengths (1 sample, off the 256/1024/8192 grids, several sounder periods per block) on a
    moving, turning UAV: the gains, Doppler and dropout states agree within 1e-9 relative."""
    prof = _variants()[name]
    ker, ref = _gain_pair(prof, geometry_step_s)
    t, pose = 0.0, _random_pose(rng, 0.0)
    for n in (1, 255, 257, 8193, 65536, 70000, 200_000, 1024, 3):
        t1 = t + n / 2e6
        nxt = Pose(t1, pose.east_m + 8.0 * (t1 - t), pose.north_m, pose.up_m + 1.0 * (t1 - t), pose.roll_deg,
                   pose.pitch_deg, pose.yaw_deg + 40.0 * (t1 - t), 8.0, 0.0, 1.0)
        g, w = ker.iq_gains(n, pose, nxt), ref.iq_gains(n, pose, nxt)
        scale = np.abs(w["re"] + 1j * w["im"]).max()
        np.testing.assert_allclose(g["re"] + 1j * g["im"], w["re"] + 1j * w["im"], rtol=1e-9, atol=1e-12 * scale)
        np.testing.assert_allclose(g["doppler_hz"], w["doppler_hz"], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(g["dropped"], w["dropped"])
        t, pose = t1, nxt


def test_iq_grid_kernels_period_aligned_blocks_equal_numpy_path():
    """Blocks of exactly one sounder period ending at ``(k + 1) period_s`` (how the emulator
    streams): the last grid point of each block falls on a period boundary, where rounding of
    the time decides the period, so the kernel must round like numpy (40 periods)."""
    prof = load_profile("testbed")
    ker, ref = _gain_pair(prof, seed=11)
    period_s, n = ker.sounder.period_s, ker.sounder.period_samples
    start = Pose(0.0, 60.0, 20.0, 35.0, 1.0, -4.0, 90.0, 5.0)
    for k in range(40):
        end = Pose((k + 1) * period_s, 60.0 + 5.0 * (k + 1) * period_s, 20.0, 35.0, 1.0, -4.0, 90.0, 5.0)
        g, w = ker.iq_gains(n, start, end), ref.iq_gains(n, start, end)
        np.testing.assert_allclose(g["re"] + 1j * g["im"], w["re"] + 1j * w["im"], rtol=1e-9,
                                   atol=1e-12 * np.abs(w["re"] + 1j * w["im"]).max())
        start = end
