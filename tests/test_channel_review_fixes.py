"""Review fixes of the channel's IQ fidelity: the yaw rate at a block's first node, the slope of a
block's last, partial gain segment, and the validation of poses, tracks and block times."""

from __future__ import annotations

import math

import numpy as np
import pytest

from channel import InputError, Link, Pose, PoseTrack, load_profile
from channel import _kernels as K
from channel.link import DROPOUT_STEP, GRID_STEP
from channel.profile import Profile

__all__: list[str] = []

ROVER = Pose(0.0, 0.0, 0.0, 1.5)
FS = 2e6
YAW_DPS = 60.0


# ---- 1. the turn rate at a block's first node -------------------------------------------------

def _turning_profile() -> Profile:
    """Dropouts driven by the yaw rate alone: start rate 0.5 per deg/s, 20-ms dropouts."""
    return load_profile("testbed").replace(dropout={"rate_hz": 0.0, "rate_per_mps": 0.0, "rate_per_dps": 0.5,
                                                    "mean_duration_s": 0.02})


def _hover(t: float) -> Pose:
    """Hovering 50 m up, 30 m from the rover, turning at ``YAW_DPS``."""
    return Pose(t, 30.0, 0.0, 50.0, yaw_deg=(YAW_DPS * t) % 360.0 - 180.0)


def _iq_dropped(block: int, seconds: float, use_kernels: bool = True) -> np.ndarray:
    """Dropout state of ``apply_iq``'s gain-grid points over ``seconds`` in ``block``-sample
    blocks (each block's last point is the next one's first: left out)."""
    link = Link(_turning_profile(), ROVER, np.random.default_rng(1))
    link.use_kernels = use_kernels
    parts = [link.iq_gains(block, _hover(tick / FS), _hover((tick + block) / FS))["dropped"][:-1]
             for tick in range(0, int(seconds * FS), block)]
    return np.concatenate(parts)


def test_turn_driven_dropouts_do_not_depend_on_the_block_size() -> None:
    """A hover turning at 60 deg/s, seeded: the dropped fraction is the same for blocks shorter
    than ``DROPOUT_STEP`` (each block's only dropout check is at its first node, whose turn rate
    was 0: no dropout at all), longer blocks and the measurement fidelity. Same seed, so the same
    candidates, each accepted with the same probability once the turn rate is right: the IQ
    fractions differ only by where the same dropout intervals are sampled (every 2 or 4 ms;
    0.02 allowed, 0.004 the largest seen over 30 seeds), the measurement's by its 32.8-ms
    sampling (0.05 allowed, about 3 sigma over 30 seeds). Each must lie within 0.1 (4 sigma over
    30 seeds) of the stationary fraction ``1 - exp(-rate * duration)`` of the Poisson-started
    dropouts (8 s of ~60-ms on/off cycles)."""
    seconds = 8.0
    short, long_ = (float(_iq_dropped(b, seconds).mean()) for b in (DROPOUT_STEP // 2, 2 * DROPOUT_STEP))
    link = Link(_turning_profile(), ROVER, np.random.default_rng(1))
    period = link.sounder.period_s
    measured = float(link.measure_many([_hover(t) for t in np.arange(1, int(seconds / period)) * period])
                     ["dropped"].mean())
    expected = 1.0 - math.exp(-0.5 * YAW_DPS * 0.02)
    assert abs(short - long_) < 0.02, (short, long_)
    assert abs(short - measured) < 0.05 and abs(long_ - measured) < 0.05, (short, long_, measured)
    for f in (short, long_, measured):
        assert abs(f - expected) < 0.1, (short, long_, measured, expected)


def test_turn_driven_dropouts_numpy_path_equals_kernel_path() -> None:
    """The plain-numpy path in blocks shorter than ``DROPOUT_STEP`` gives the kernel's dropout
    states, and sees the turn: over 1 s its fraction lies within 0.25 (about 3.5 sigma) of the
    stationary one (it was 0)."""
    ker, ref = _iq_dropped(DROPOUT_STEP // 2, 1.0, True), _iq_dropped(DROPOUT_STEP // 2, 1.0, False)
    np.testing.assert_array_equal(ref, ker)
    assert abs(ref.mean() - (1.0 - math.exp(-0.5 * YAW_DPS * 0.02))) < 0.25, ref.mean()


@pytest.mark.parametrize("use_kernels", [True, False])
def test_block_first_node_keeps_the_turn_rate(use_kernels: bool) -> None:
    """A block's first node lies at the previous block's last: it keeps that node's rate
    (not 0), in the kernel and in the numpy path alike."""
    link = Link(_turning_profile(), ROVER, np.random.default_rng(1))
    link.use_kernels = use_kernels
    n = 4096
    for i in range(3):
        t0, t1 = i * n / FS, (i + 1) * n / FS
        rows = link._block_nodes(n, t0, t1, _hover(t0), _hover(t1))
        want = [0.0, YAW_DPS] if i == 0 else [YAW_DPS, YAW_DPS]  # the very first node has no history
        np.testing.assert_allclose(rows["turn_dps"], want, rtol=1e-9, atol=1e-9)


def test_equal_time_nodes_keep_the_rate_in_both_paths() -> None:
    """Repeated node times (inside a call and across calls): the kernel and the numpy path give
    the same rates, the repeated node the rate of the one before it."""
    prof = _turning_profile()
    ker, ref = Link(prof, ROVER, np.random.default_rng(2)), Link(prof, ROVER, np.random.default_rng(2))
    ref.use_kernels = False
    start, end = _hover(0.0), Pose(1.0, 35.0, 2.0, 48.0, yaw_deg=-120.0)
    rate = (-120.0 - start.yaw_deg + 180.0) % 360.0 - 180.0  # deg over the 1-s block, the short way
    calls = (np.array([0.0, 0.0, 0.25]), np.array([0.25, 0.5, 0.5, 0.5]), np.array([0.5]), np.array([0.75]))
    want_rates = ([0.0, 0.0, rate], [rate] * 4, [rate], [rate])  # the first node has no history
    for tt, want_rate in zip(calls, want_rates):
        got = ker._node_rows(tt, 0.0, 1.0, start, end)
        want = ref._node_rows(tt, 0.0, 1.0, start, end)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(got[:, 4], want_rate, rtol=1e-9)
    np.testing.assert_allclose(ker._st, ref._st, rtol=1e-12)


# ---- 2. the last, partial gain segment of a block --------------------------------------------

def _link_grid(n: int, step: int) -> np.ndarray:
    """``Link``'s gain-grid sample positions: ``min(i step, n)``."""
    return np.minimum(np.arange(-(-n // step) + 1) * step, n).astype(np.float64)


def _ref_apply(x: np.ndarray, state: np.ndarray, pos: np.ndarray, g: np.ndarray, dmu: float,
               dphase: float) -> np.ndarray:
    """The kernel without noise or clipping, the obvious way: the gain interpolated linearly
    between its points at sample positions ``pos``."""
    i = np.arange(x.size)
    xx = x.astype(np.complex128)
    prev = np.concatenate([[complex(state[2], state[3])], xx[:-1]])
    mu = (state[0] + i * dmu) % 1.0
    gain = np.interp(i, pos, g.real) + 1j * np.interp(i, pos, g.imag)
    return (((1.0 - mu) * xx + mu * prev) * gain * np.exp(1j * (state[1] + i * dphase))).astype(np.complex64)


def _run(x: np.ndarray, state: np.ndarray, g: np.ndarray, step: int, dmu: float, dphase: float,
         counter0: int = 0) -> np.ndarray:
    out = np.empty_like(x)
    K.apply_channel_kernel(x, out, state, g.real.copy(), g.imag.copy(), step, dmu, dphase, np.zeros(g.size),
                           np.uint64(1), np.uint64(counter0), 0.0, True)
    return out


def test_partial_last_segment_reaches_the_last_point() -> None:
    """The reviewer's case: points 1, 1, 2 at samples 0, 256, 300; sample 299 is 43/44 of the way."""
    out = _run(np.ones(300, np.complex64), np.zeros(4), np.array([1.0, 1.0, 2.0], complex), 256, 0.0, 0.0)
    assert out[-1].real == pytest.approx(1.0 + 43.0 / 44.0, rel=1e-6)
    np.testing.assert_allclose(out.real, np.interp(np.arange(300), [0, 256, 300], [1.0, 1.0, 2.0]), rtol=1e-6)


@pytest.mark.parametrize("n", [1, 2, 255, 256, 257, 300, 1000, 4097])
def test_kernel_on_link_grid_equals_reference(rng: np.random.Generator, n: int) -> None:
    """Random samples and gains on ``Link``'s grid (last point at ``n``) against the reference;
    float32 rounding (2e-6 of full scale)."""
    x = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
    pos = _link_grid(n, GRID_STEP)
    g = rng.standard_normal(pos.size) + 1j * rng.standard_normal(pos.size)
    state = np.array([0.3, 1.1, 0.2, -0.4])
    want = _ref_apply(x, state, pos, g, 2.3e-3, 0.01)
    got = _run(x, state, g, GRID_STEP, 2.3e-3, 0.01)
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-6 * max(1.0, np.abs(want).max()))


def test_kernel_chunks_off_the_grid_equal_one_shot(rng: np.random.Generator) -> None:
    """A gain linear in the sample index, put on each chunk's own grid (chunks of 300, 1, 257 and
    random lengths): every grid represents it exactly, so the chunks equal one shot within float32
    rounding (2e-6 of full scale)."""
    n = 20_000
    x = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
    a, b = 0.7 - 0.2j, (1.5 + 0.9j) / n

    def gain(pos: np.ndarray) -> np.ndarray:
        return a + b * pos

    dmu, dphase = math.sqrt(2.0) * 1e-4, 0.003  # mu wraps between samples: no rounding decides a slip
    one = _run(x, np.zeros(4), gain(_link_grid(n, GRID_STEP)), GRID_STEP, dmu, dphase)
    cuts = [300, 1, 257, *rng.integers(1, 3000, 40)]
    st, parts, s = np.zeros(4), [], 0
    for c in cuts:
        e = min(s + int(c), n)
        parts.append(_run(x[s:e], st, gain(s + _link_grid(e - s, GRID_STEP)), GRID_STEP, dmu, dphase, s))
        s = e
        if s == n:
            break
    if s < n:
        parts.append(_run(x[s:], st, gain(s + _link_grid(n - s, GRID_STEP)), GRID_STEP, dmu, dphase, s))
    np.testing.assert_allclose(np.concatenate(parts), one, rtol=0, atol=2e-6 * np.abs(one).max())


def _steady_profile() -> Profile:
    """testbed with every random part off (the fading, the dropouts, the loss of lock and the
    noise change with where a block's evaluation points fall); the carrier and clock offsets on."""
    return load_profile("testbed").replace(
        noise={"enabled": False}, fading={"enabled": False}, dropout={"rate_hz": 0.0, "rate_per_mps": 0.0},
        receiver={"track_level_db": -200.0, "overhead_elevation_deg": (), "overhead_unlock": ()},
        impairments={"clock_ppm": 2.0, "cfo_hz": 1500.0})


@pytest.mark.parametrize("use_kernels", [True, False])
def test_link_chunks_off_the_gain_grid_equal_one_shot(rng: np.random.Generator, use_kernels: bool) -> None:
    """apply_iq in blocks of 300, 1, 257 and random lengths equals one block, for a UAV closing
    at ~3 m/s (a LOS Doppler phase of theta per 256-sample segment). The grids put their points
    in different places, and each linear interpolation of the rotating gain lies within
    1 - cos(theta / 2) ~ theta^2 / 8 of it, so sample i may differ by theta^2 / 4 of
    ``|g| (|x[i]| + |x[i - 1]|)`` (it meets the fractional delay), plus 1e-6 of full scale for
    float32 rounding; the wrong slope gave 25 times that."""
    n = 1 << 16
    x = (0.3 * (rng.standard_normal(n) + 1j * rng.standard_normal(n))).astype(np.complex64)
    start = Pose(0.0, 80.0, 0.0, 30.0, ve_mps=-3.0)
    links = [Link(_steady_profile(), ROVER, np.random.default_rng(3)) for _ in range(3)]
    for link in links:
        link.use_kernels = use_kernels
    g = links[2].iq_gains(n, start, start.at(n / FS))
    one = links[0].apply_iq(x, start, start.at(n / FS))
    cuts = [300, 1, 257, *rng.integers(1, 3000, 200)]
    parts, s = [], 0
    for c in cuts:
        e = min(s + int(c), n)
        parts.append(links[1].apply_iq(x[s:e], start.at(s / FS), start.at(e / FS)))
        s = e
        if s == n:
            break
    assert s == n
    chunked = np.concatenate(parts)
    theta = 2.0 * math.pi * (3.0 / links[0].wavelength_m) * GRID_STEP / FS
    mag = np.abs(x).astype(np.float64)
    bound = (theta ** 2 / 4.0) * np.abs(g["re"] + 1j * g["im"]).max() * (mag + np.roll(mag, 1)) \
        + 1e-6 * np.abs(one).max()
    err = np.abs(chunked.astype(np.complex128) - one)
    assert np.all(err <= bound), f"worst error {float((err / bound).max()):.3g} of the bound"


# ---- 3. validation of tracks, poses and block times -------------------------------------------

def test_pose_track_refuses_bad_velocity_shapes_and_non_finite_values() -> None:
    t = [0.0, 1.0, 2.0]
    with pytest.raises(InputError, match="ve_mps"):
        PoseTrack(t, [0, 1, 2], [0, 0, 0], [5, 5, 5], ve_mps=[1.0, 2.0])
    with pytest.raises(InputError, match="vu_mps"):
        PoseTrack(t, [0, 1, 2], [0, 0, 0], [5, 5, 5], vu_mps=[[1.0, 2.0, 3.0]])
    with pytest.raises(InputError, match="north_m"):
        PoseTrack(t, [0, 1, 2], [0, math.nan, 0], [5, 5, 5])
    with pytest.raises(InputError, match="t_s"):
        PoseTrack([0.0, 1.0, math.inf], [0, 1, 2], [0, 0, 0], [5, 5, 5])
    with pytest.raises(InputError, match="vn_mps"):
        PoseTrack(t, [0, 1, 2], [0, 0, 0], [5, 5, 5], vn_mps=[0.0, math.inf, 0.0])
    assert PoseTrack(t, [0, 1, 2], [0, 0, 0], [5, 5, 5], ve_mps=[2.0, 2.0, 2.0]).ve_mps.tolist() == [2.0] * 3


def test_measure_many_dict_fields() -> None:
    """A dict of columns needs the time and position; attitude and velocity default to a Pose's
    (0); a missing, unknown, misshapen or non-finite column is an InputError naming it."""
    prof = load_profile("testbed")
    t = np.arange(1, 21) * 0.03276
    cols = {"t_s": t, "east_m": 30.0 + 2.0 * t, "north_m": np.zeros(t.size), "up_m": np.full(t.size, 40.0)}
    got = Link(prof, ROVER, np.random.default_rng(4)).measure_many(cols)
    want = Link(prof, ROVER, np.random.default_rng(4)).measure_many(
        [Pose(float(a), float(b), 0.0, 40.0) for a, b in zip(t, cols["east_m"])])
    for k in ("power_db", "quality_db", "signal_db"):
        np.testing.assert_array_equal(got[k], want[k])
    link = Link(prof, ROVER, np.random.default_rng(4))
    with pytest.raises(InputError, match="up_m"):
        link.measure_many({k: v for k, v in cols.items() if k != "up_m"})
    with pytest.raises(InputError, match="yaw"):
        link.measure_many({**cols, "yaw": np.zeros(t.size)})
    with pytest.raises(InputError, match="roll_deg"):
        link.measure_many({**cols, "roll_deg": np.zeros(3)})
    with pytest.raises(InputError, match="t_s"):
        link.measure_many({**cols, "t_s": np.where(t > 0.3, math.nan, t)})
    with pytest.raises(InputError, match="east_m"):
        link.measure_many([Pose(1.0, math.inf, 0.0, 40.0)])
    with pytest.raises(InputError, match="t_s"):
        link.measure(Pose(math.nan, 30.0, 0.0, 40.0))


@pytest.mark.parametrize("use_kernels", [True, False])
def test_iq_block_times_and_poses_are_checked(use_kernels: bool) -> None:
    """Block times must be finite and not run backwards, the poses Poses with finite fields; a
    refused block leaves the link's streaming state as it was."""
    link = Link(_turning_profile(), ROVER, np.random.default_rng(5))
    link.use_kernels = use_kernels
    x = np.ones(1000, np.complex64)
    link.apply_iq(x, _hover(0.0), _hover(0.0005))
    st, drop = link._st.copy(), link.dropout.state.copy()
    bad = [(_hover(0.002), _hover(0.001), "t1"), (Pose(math.nan, 30.0, 0.0, 50.0), _hover(0.001), "t_s"),
           (_hover(0.0005), Pose(math.inf, 30.0, 0.0, 50.0), "t_s"),
           (_hover(0.0005), Pose(0.001, 30.0, 0.0, 50.0, yaw_deg=math.nan), "yaw_deg"),
           ((0.0005, 30.0, 0.0, 50.0), _hover(0.001), "Pose")]
    for a, b, what in bad:
        with pytest.raises(InputError, match=what):
            link.apply_iq(x, a, b)
        with pytest.raises(InputError, match=what):
            link.iq_gains(x.size, a, b)
    np.testing.assert_array_equal(link._st, st)
    np.testing.assert_array_equal(link.dropout.state, drop)
    assert link.apply_iq(x, _hover(0.0005), _hover(0.0005)).size == x.size  # a zero-length span is fine
