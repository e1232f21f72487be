"""Review fixes of the channel's IQ fidelity: the yaw rate at a block's first node, the slope of a
block's last, partial gain segment, and the validation of poses, tracks and block times; and of
its inputs and outputs: profile TOML escaping, the [fit] record, huge integers,
``Profile.replace``, the transmitter pose, flight CSV line numbers / BOM / empty and extra cells,
flights without airborne rows, duplicate flights, strict ``--json`` and unwritable outputs."""

from __future__ import annotations

import datetime
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from channel import ConfigError, InputError, Link, Pose, PoseTrack, load_profile
from channel import _kernels as K
from channel.cli import main
from channel.flights import read_flight
from channel.link import DROPOUT_STEP, GRID_STEP
from channel.loo import free_space_baseline, leave_one_out
from channel.profile import Profile, profile_to_toml
from channel.validate import validate_flights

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
    prev = np.concatenate([[0.0], xx[:-1]])  # a two-sample ring at the stream's start: zero before it
    mu = (state[0] + i * dmu) % 1.0
    gain = np.interp(i, pos, g.real) + 1j * np.interp(i, pos, g.imag)
    return (((1.0 - mu) * xx + mu * prev) * gain * np.exp(1j * (state[1] + i * dphase))).astype(np.complex64)


def _run(x: np.ndarray, state: np.ndarray, g: np.ndarray, step: int, dmu: float, dphase: float,
         counter0: int = 0, ring: np.ndarray | None = None) -> np.ndarray:
    """The kernel with a two-sample ring (a fractional delay, the sample before the block) unless given."""
    out = np.empty_like(x)
    ring = np.zeros(2, np.complex64) if ring is None else ring
    K.apply_channel_kernel(x, out, state, ring, g.real.copy(), g.imag.copy(), step, dmu, dphase,
                           np.zeros(g.size), np.uint64(1), np.uint64(counter0), 0.0, True)
    return out


def test_partial_last_segment_reaches_the_last_point() -> None:
    """The reviewer's case: points 1, 1, 2 at samples 0, 256, 300; sample 299 is 43/44 of the way."""
    out = _run(np.ones(300, np.complex64), np.zeros(2), np.array([1.0, 1.0, 2.0], complex), 256, 0.0, 0.0)
    assert out[-1].real == pytest.approx(1.0 + 43.0 / 44.0, rel=1e-6)
    np.testing.assert_allclose(out.real, np.interp(np.arange(300), [0, 256, 300], [1.0, 1.0, 2.0]), rtol=1e-6)


@pytest.mark.parametrize("n", [1, 2, 255, 256, 257, 300, 1000, 4097])
def test_kernel_on_link_grid_equals_reference(rng: np.random.Generator, n: int) -> None:
    """Random samples and gains on ``Link``'s grid (last point at ``n``) against the reference;
    float32 rounding (2e-6 of full scale)."""
    x = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
    pos = _link_grid(n, GRID_STEP)
    g = rng.standard_normal(pos.size) + 1j * rng.standard_normal(pos.size)
    state = np.array([0.3, 1.1])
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
    one = _run(x, np.zeros(2), gain(_link_grid(n, GRID_STEP)), GRID_STEP, dmu, dphase)
    cuts = [300, 1, 257, *rng.integers(1, 3000, 40)]
    st, ring, parts, s = np.zeros(2), np.zeros(2, np.complex64), [], 0
    for c in cuts:
        e = min(s + int(c), n)
        parts.append(_run(x[s:e], st, gain(s + _link_grid(e - s, GRID_STEP)), GRID_STEP, dmu, dphase, s, ring))
        s = e
        if s == n:
            break
    if s < n:
        parts.append(_run(x[s:], st, gain(s + _link_grid(n - s, GRID_STEP)), GRID_STEP, dmu, dphase, s, ring))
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


# ---- 4. profile TOML: escaping, the [fit] record, huge integers, Profile.replace -------------

# what channel.fit.fit_profile writes into [fit]: it must keep loading to the identical record
FIT_RECORD = {"flights": ["team1_loc1", "team2_loc3"], "seed": 0, "iterations": 3, "noise_bin_db": -39.733,
              "residual_sigma_1s_db": 5.192, "level_per_flight_db": [2.054, -2.054]}


def test_profile_toml_escapes_control_characters_and_odd_keys(tmp_path: Path) -> None:
    """A newline, tab or other control character in a string (and a [fit] key that is not a bare
    TOML key) was written raw: `show` and `fit` output did not load back."""
    text = 'line one\nline two\ttab \r \x01 \x1f \x7f "quoted" back\\slash \u00e9'
    prof = load_profile("free").replace(description=text, source="cmd\x02", fit={**FIT_RECORD, "odd key": {"a.b": 1}})
    toml_text = profile_to_toml(prof, header="Command: fit --out a\x01b.toml")
    tomllib.loads(toml_text)  # was: Illegal character '\n'
    assert "\\n" in toml_text and "\\t" in toml_text and "\\u0001" in toml_text and "\\u007F" in toml_text
    path = tmp_path / "p.toml"
    path.write_text(toml_text, encoding="utf-8")
    back = load_profile(path)
    assert back == prof and back.description == text and back.fit["odd key"] == {"a.b": 1}
    assert back.digest() == prof.digest() == load_profile("free").digest()


@pytest.mark.parametrize("body,key", [
    ("when = 2020-01-01", r"\[fit\] when"),
    ("x = nan", r"\[fit\] x"),
    ("y = [1, inf]", r"\[fit\] y\[1\]"),
    ("sub = { z = 2020-01-01T10:00:00 }", r"\[fit\] sub\.z"),
    ("big = 1" + "0" * 30, r"\[fit\] big"),
])
def test_fit_record_holds_plain_finite_values(tmp_path: Path, body: str, key: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """A date came back as ``datetime.date(...)`` (not TOML) and broke ``show --json`` with a
    TypeError; ``nan`` came back as the string "nan". The record fit() writes loads unchanged."""
    path = tmp_path / "p.toml"
    path.write_text(f"[fit]\n{body}\n")
    with pytest.raises(ConfigError, match=rf"p\.toml: {key}"):
        load_profile(path)
    for extra in ([], ["--json"]):
        assert main(["show", str(path), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("foxhunt channel show: error: ") and "[fit]" in err and "\n" not in err
    good = tmp_path / "good.toml"
    good.write_text(profile_to_toml(load_profile("testbed").replace(fit=FIT_RECORD)))
    back = load_profile(good).fit
    assert back == FIT_RECORD and repr(back) == repr(FIT_RECORD)  # ints stay ints, floats floats


@pytest.mark.parametrize("body,key", [
    ("[link]\ntx_power_dbm = 1" + "0" * 400, r"\[link\] tx_power_dbm"),
    ("[link]\nexcess_distance_m = [0, 1" + "0" * 400 + "]\nexcess_loss_db = [0, 1]", r"\[link\] excess_distance_m"),
])
def test_huge_toml_integer_is_a_config_error(tmp_path: Path, body: str, key: str) -> None:
    """math.isfinite(10**400) raised OverflowError (a traceback); the message stays short."""
    path = tmp_path / "p.toml"
    path.write_text(body + "\n")
    with pytest.raises(ConfigError, match=rf"p\.toml: {key} = .*finite number") as exc:
        load_profile(path)
    assert len(str(exc.value)) < 300


@pytest.mark.parametrize("changes,key", [
    ({"link": {"tx_power_dbm": math.nan}}, r"\[link\] tx_power_dbm"),
    ({"noise": {"noise_figure_db": math.inf}}, r"\[noise\] noise_figure_db"),
    ({"receiver": {"overhead_elevation_deg": (10.0, 80.0), "overhead_unlock": (0.5, 7.0)}}, r"\[receiver\] overhead_unlock"),
    ({"link": {"tx_powr_dbm": 1.0}}, r"\[link\] tx_powr_dbm: unknown key"),
    ({"linkk": {"tx_power_dbm": 1.0}}, r"linkk: unknown"),
    ({"fit": {"when": datetime.date(2020, 1, 1)}}, r"\[fit\] when"),
    ({"description": 5}, r"\[profile\] description"),
])
def test_profile_replace_validates_like_loading(changes: dict, key: str) -> None:
    """``replace`` used dataclasses.replace: a NaN power, an unlock probability of 7 or a date in
    the fit record were accepted, an unknown key was a bare TypeError. Valid changes (tuples,
    numpy scalars, fit records) give the same profile as before."""
    p = load_profile("testbed")
    with pytest.raises(ConfigError, match=rf"Profile\.replace: {key}"):
        p.replace(**changes)
    assert p.replace() == p and p.replace(fit=dict(p.fit)).digest() == p.digest()
    q = p.replace(link={"excess_distance_m": (), "excess_loss_db": ()}, receiver={"track_level_db": np.float64(-20.0)},
                  name="other", fit=FIT_RECORD)
    assert q.link.excess_distance_m == () and q.receiver.track_level_db == -20.0 and q.name == "other"
    assert type(q.receiver.track_level_db) is float and q.fit == FIT_RECORD


@pytest.mark.parametrize("pose,field", [
    (Pose(0.0, math.nan, 0.0, 1.5), "east_m"),
    (Pose(0.0, 0.0, 0.0, math.inf), "up_m"),
    (Pose(math.nan, 0.0, 0.0, 1.5), "t_s"),
    (Pose(0.0, 0.0, 0.0, 1.5, vn_mps=-math.inf), "vn_mps"),
    (Pose(0.0, "10", 0.0, 1.5), "east_m"),  # type: ignore[arg-type]
    (Pose(0.0, 10 ** 400, 0.0, 1.5), "east_m"),
])
def test_link_refuses_a_non_finite_transmitter_pose(pose: Pose, field: str) -> None:
    """Receiver poses were checked, the transmitter's not: a NaN position gave NaN geometry."""
    with pytest.raises(InputError, match=rf"tx_pose\.{field}=.* is not a finite number"):
        Link("testbed", pose, np.random.default_rng(0))


# ---- 5. flight CSVs: line numbers, BOM, empty and extra cells --------------------------------

CSV_HEADER = "t_s,lat_deg,lon_deg,alt_m,roll_deg,pitch_deg,yaw_deg,speed_mps,vz_mps,power_db,quality_db\n"
CSV_SIDECAR = {"rover_lat_deg": 35.7005, "rover_lon_deg": -78.69}


def _row(i: int, alt: float = 20.0, lat: str = "35.7", vz: str = "0.0", power: float = -30.0) -> str:
    return f"{i * 0.03276:.5f},{lat},-78.69,{alt + 0.1 * i:.1f},0,0,0,5.0,{vz},{power},70\n"


def _csv(folder: Path, rows: list[str], name: str = "f.csv", prefix: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(prefix + CSV_HEADER + "".join(rows), encoding="utf-8")
    path.with_suffix(".json").write_text(json.dumps(CSV_SIDECAR))
    return path


def test_flight_error_lines_count_blank_lines(tmp_path: Path) -> None:
    """The checks after reading assumed no blank line before the row: the line was 2 short."""
    rows = [_row(0), _row(1), _row(2), "\n", "\n", _row(3), _row(4, lat="135.7")]  # the bad row is line 8
    with pytest.raises(InputError, match=r"f\.csv:8: column lat_deg: 135\.7 out of"):
        read_flight(_csv(tmp_path, rows))
    rows = [_row(0), _row(1), "\n", "\n", "\n", _row(2), _row(2)]  # the repeated time is line 8
    with pytest.raises(InputError, match=r"f\.csv:8: t_s = 0\.06552 does not increase"):
        read_flight(_csv(tmp_path, rows))


def test_flight_with_a_utf8_byte_order_mark_reads(tmp_path: Path) -> None:
    """An Excel export starts with a BOM: it was "missing column(s) t_s (have: \\ufefft_s ...)"."""
    f = read_flight(_csv(tmp_path, [_row(i) for i in range(5)], prefix="\ufeff"))
    assert len(f) == 5 and f.t_s[1] == pytest.approx(0.03276)


def test_flight_empty_vz_cell_is_a_missing_value_and_extra_fields_are_refused(tmp_path: Path) -> None:
    """The docstring says vz_mps may be missing: an empty cell was "'' is not a number" while
    "nan" was fine (both now drop the column for the altitudes' gradient). A row with more
    fields than the header was accepted silently."""
    rows = [_row(i) for i in range(6)]
    empty = read_flight(_csv(tmp_path, rows[:3] + [_row(3, vz="")] + rows[4:], name="e.csv"))
    nan = read_flight(_csv(tmp_path, rows[:3] + [_row(3, vz="nan")] + rows[4:], name="n.csv"))
    np.testing.assert_array_equal(empty.track.vu_mps, nan.track.vu_mps)
    assert np.all(np.isfinite(empty.track.vu_mps))
    with pytest.raises(InputError, match=r"x\.csv:4: 12 fields, expected 11"):
        read_flight(_csv(tmp_path, rows[:2] + [_row(2).rstrip("\n") + ",extra\n"] + rows[3:], name="x.csv"))


# ---- 6. validation: airborne rows, duplicate flights, strict JSON ----------------------------

def test_flight_without_airborne_rows_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """A flight that never leaves the ground (alt_m < 5) "validated" with NaN everywhere, rc 0."""
    ground = _csv(tmp_path, [_row(i, alt=0.0) for i in range(40)], name="ground.csv")
    good = _csv(tmp_path, [_row(i) for i in range(40)], name="good.csv")
    with pytest.raises(InputError, match=r"ground\.csv: no airborne rows \(alt_m >= 5\)"):
        validate_flights([read_flight(good), read_flight(ground)], "free", n_seeds=1)
    assert main(["validate", "--flights", str(ground), "--profile", "free", "--n-seeds", "1", "--json"]) == 2
    assert "ground.csv: no airborne rows (alt_m >= 5)" in capsys.readouterr().err

    def no_fit(*args, **kwargs):
        raise AssertionError("fitted before the flights were checked")

    monkeypatch.setattr("channel.fit.fit_profile", no_fit)
    with pytest.raises(InputError, match=r"ground\.csv: no airborne rows"):
        leave_one_out([read_flight(good), read_flight(ground)], n_seeds=1)


def test_free_space_baseline_without_locked_rows_is_an_input_error(tmp_path: Path) -> None:
    """Training flights that never lock gave the median of nothing: a NaN transmit level."""
    lost = read_flight(_csv(tmp_path, [_row(i).replace(",70\n", ",40\n") for i in range(40)], name="lost.csv"))
    with pytest.raises(InputError, match=r"free-space baseline: the training flights have no locked airborne rows"):
        free_space_baseline(load_profile("testbed"), [lost])


def test_flights_with_the_same_stem_keep_their_own_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Results were keyed by the file stem: a/flight.csv and b/flight.csv gave one row (the
    second). Now they are told apart by their folder; the same file twice is refused."""
    a = read_flight(_csv(tmp_path / "a", [_row(i, power=-30.0) for i in range(40)], name="flight.csv"))
    b = read_flight(_csv(tmp_path / "b", [_row(i, power=-60.0) for i in range(40)], name="flight.csv"))
    c = read_flight(_csv(tmp_path, [_row(i) for i in range(40)], name="other.csv"))
    res = validate_flights([a, b, c], "free", n_seeds=1)
    assert list(res["flights"]) == ["a/flight", "b/flight", "other"]
    assert res["flights"]["a/flight"]["median_power_real_db"] == -30.0
    assert res["flights"]["b/flight"]["median_power_real_db"] == -60.0
    again = read_flight(tmp_path / "a" / "flight.csv")
    with pytest.raises(InputError, match=r"flight\.csv: the same flight file is given twice"):
        validate_flights([a, c, again], "free", n_seeds=1)

    def no_fit(*args, **kwargs):
        raise AssertionError("fitted a flight on itself")

    monkeypatch.setattr("channel.fit.fit_profile", no_fit)
    with pytest.raises(InputError, match=r"the same flight file is given twice"):
        leave_one_out([a, again], n_seeds=1)


def test_validate_json_is_strict(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A 40-row flight has no bin with enough rows: its RMSEs were written as bare NaN tokens."""
    path = _csv(tmp_path, [_row(i) for i in range(40)])
    assert main(["validate", "--flights", str(path), "--profile", "free", "--n-seeds", "1", "--json"]) == 0

    def no_constant(token: str):
        raise AssertionError(f"{token} is not JSON")

    out = json.loads(capsys.readouterr().out, parse_constant=no_constant)
    assert out["flights"]["f"]["rmse_elevation_db"] is None and out["summary"]["mean_rmse_distance_db"] is None
    assert out["flights"]["f"]["rows"] == 40


# ---- 7. CLI: outputs checked before the work, the command list ---------------------------------

def _forbid(monkeypatch: pytest.MonkeyPatch, target: str) -> None:
    def forbidden(*args, **kwargs):
        raise AssertionError(f"{target} ran before the output was checked")

    monkeypatch.setattr(target, forbidden)


@pytest.mark.parametrize("command,target", [("fit", "channel.fit.fit_profile"),
                                            ("replay", "channel.replay.replay_flight")])
def test_unwritable_out_is_refused_before_the_work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str], command: str,
                                                   target: str) -> None:
    """``fit --out`` was only tried after the whole (minutes-long) fit."""
    path = str(_csv(tmp_path, [_row(i) for i in range(40)]))
    _forbid(monkeypatch, target)
    flights = ["--flights", path] if command == "fit" else ["--flight", path, "--profile", "free"]
    for out, why in ((tmp_path / "missing" / "p.out", "does not exist"), (tmp_path, "it is a folder")):
        assert main([command, *flights, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"foxhunt channel {command}: error: {out}: cannot write --out") and why in err


def test_unwritable_plot_folder_is_refused_before_validating(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    """The --plot folder was only made after every replay."""
    path = str(_csv(tmp_path, [_row(i) for i in range(40)]))
    (tmp_path / "file").write_text("")
    _forbid(monkeypatch, "channel.validate.validate_flights")
    plot = tmp_path / "file" / "plots"
    assert main(["validate", "--flights", path, "--profile", "free", "--plot", str(plot)]) == 2
    assert f"{plot}: cannot create plot folder" in capsys.readouterr().err
    if Path("/proc/self").is_dir():  # a folder where nothing can be created: savefig's traceback
        assert main(["validate", "--flights", path, "--profile", "free", "--plot", "/proc/self"]) == 2
        assert "/proc/self: cannot write plots (--plot)" in capsys.readouterr().err


def test_a_plot_that_cannot_be_written_is_an_input_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """savefig's OSError was a traceback after all the replays."""
    path = str(_csv(tmp_path, [_row(i) for i in range(40)]))
    (tmp_path / "plots" / "f.png").mkdir(parents=True)  # the plot's name is taken by a folder
    assert main(["validate", "--flights", path, "--profile", "free", "--n-seeds", "1",
                 "--plot", str(tmp_path / "plots")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]  # after the replays' progress lines
    assert err.startswith("foxhunt channel validate: error: ") and "f.png: cannot write plot" in err


def test_unknown_command_lists_serve(capsys: pytest.CaptureFixture[str]) -> None:
    """``serve`` is a command (main dispatches it before parsing) but the choices left it out."""
    with pytest.raises(SystemExit) as exc:
        main(["bogus"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'bogus'" in err and "'serve'" in err.split("choose from")[-1]
