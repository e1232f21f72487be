"""A link used at large absolute stream times (a clock set to UNIX or GPS time): the loss-of-lock
draws start at the first period asked for, not at period 0, and old draws are released, so
memory and time do not grow with the clock (before, a pose at 3e6 s drew 9e7 periods first and
one at 1.7e9 s could not finish)."""

from __future__ import annotations

import numpy as np

from channel import Link, Pose, load_profile
from channel.fading import FAR_ORIGIN_S, MAX_FADING_CYCLES
from channel.link import TRACK_BLOCK

ROVER = Pose(0.0, 3.0, -4.0, 1.5)
UNIX_S = 1.7e9


def _profile():
    return load_profile("testbed").replace(receiver={"track_level_db": 5.0, "track_width_db": 3.0})


def test_a_far_first_period_draws_as_period_zero_does() -> None:
    """Periods K + i of a link first asked at K (beyond FAR_ORIGIN_S) get the draws
    that periods i of a link started at 0 get: the same losses, one shot or in chunks."""
    levels = np.linspace(-10.0, 20.0, 300)
    near = Link(_profile(), ROVER, np.random.default_rng(4)).tracking_loss_db(np.arange(300), levels)
    k0 = int(UNIX_S / 0.032768)
    assert k0 * 0.032768 > FAR_ORIGIN_S
    far = Link(_profile(), ROVER, np.random.default_rng(4))
    got = np.concatenate([far.tracking_loss_db(k0 + np.arange(a, min(a + 7, 300)), levels[a:a + 7])
                          for a in range(0, 300, 7)])
    np.testing.assert_array_equal(got, near)
    assert far._track_u.shape[1] == TRACK_BLOCK
    assert (near > 0).any() and (near == 0).any()


def test_a_stream_from_zero_keeps_its_draws() -> None:
    """A link used from t = 0 draws from period 0 in blocks of TRACK_BLOCK, as every seed did
    before (the measured figures in the README depend on it)."""
    link = Link(_profile(), ROVER, np.random.default_rng(4))
    link.tracking_loss_db(np.arange(10), np.zeros(10))
    want = np.random.default_rng(4).spawn(7)[6].uniform(size=(3, TRACK_BLOCK))
    np.testing.assert_array_equal(link._track_u, want)
    assert link._track_st[3] == 0.0


def test_long_runs_release_old_draws_and_equal_one_shot() -> None:
    """50,000 periods in chunks of 1000 keep at most two blocks of draws and give the losses
    of one call over all of them."""
    levels = np.random.default_rng(1).uniform(-10.0, 20.0, 50_000)
    one = Link(_profile(), ROVER, np.random.default_rng(9)).tracking_loss_db(np.arange(50_000), levels)
    link = Link(_profile(), ROVER, np.random.default_rng(9))
    parts, widest = [], 0
    for a in range(0, 50_000, 1000):
        parts.append(link.tracking_loss_db(np.arange(a, a + 1000), levels[a:a + 1000]))
        widest = max(widest, link._track_u.shape[1])
    np.testing.assert_array_equal(np.concatenate(parts), one)
    assert widest <= 2 * TRACK_BLOCK


def test_both_fidelities_run_at_unix_time_and_a_seed_reproduces() -> None:
    """measure_many and apply_iq at 1.7e9 s finish with bounded draws; a seed gives the same
    numbers twice."""
    runs = []
    for _ in range(2):
        link = Link(load_profile("testbed"), ROVER, np.random.default_rng(3))
        t = UNIX_S + np.arange(200) / 30.5
        m = link.measure_many({"t_s": t, "east_m": 40.0 + 0.2 * np.arange(200), "north_m": np.full(200, 10.0),
                               "up_m": np.full(200, 40.0)})
        x = np.ones(16384, np.complex64)
        t1 = float(t[-1]) + 0.1
        y = link.apply_iq(x, Pose(t1, 80.0, 10.0, 40.0), Pose(t1 + x.size / 2e6, 80.1, 10.0, 40.0))
        assert link._track_u.shape[1] <= 2 * TRACK_BLOCK
        runs.append((m["power_db"], m["quality_db"], y))
    for a, b in zip(runs[0], runs[1]):
        np.testing.assert_array_equal(a, b)
    assert np.isfinite(runs[0][0]).all() and np.isfinite(runs[0][2]).all()


def test_fading_starts_at_the_first_time_far_from_zero_and_refuses_to_overflow() -> None:
    """Near 0 the Doppler cycles count from t = 0 (as before), far from it from the first time;
    a phase beyond MAX_FADING_CYCLES is an error in both fidelities, never NaN samples."""
    from channel.errors import ChannelError

    link = Link(load_profile("testbed"), ROVER, np.random.default_rng(3))
    assert link.fading.advance(10.0, 50.0) == 500.0
    link = Link(load_profile("testbed"), ROVER, np.random.default_rng(3))
    assert link.fading.advance(UNIX_S, 50.0) == 0.0
    assert link.fading.advance(UNIX_S + 2.0, 50.0) == 100.0
    with np.testing.assert_raises_regex(ChannelError, "Doppler cycles"):
        link.fading.advance(UNIX_S + 2.0 + MAX_FADING_CYCLES / 50.0, 50.0)
    for use_kernels in (True, False):
        link = Link(load_profile("testbed"), ROVER, np.random.default_rng(3))
        link.use_kernels = use_kernels
        x = np.ones(4096, np.complex64)
        link.apply_iq(x, Pose(0.0, 80.0, 10.0, 40.0), Pose(x.size / 2e6, 80.0, 10.0, 40.0))
        link._iq_fading_cycles = MAX_FADING_CYCLES * 1.01
        with np.testing.assert_raises_regex(ChannelError, "Link.apply_iq: the fading has run"):
            link.apply_iq(x, Pose(1.0, 80.0, 10.0, 40.0), Pose(1.0 + x.size / 2e6, 80.0, 10.0, 40.0))
