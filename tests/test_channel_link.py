"""Link: the realisation, measurement fidelity and IQ fidelity (public behaviour)."""

from __future__ import annotations

import numpy as np
import pytest

from channel import ConfigError, InputError, Link, Pose, load_profile
from channel.estimator import REF_POWER_DB
from channel.propagation import free_space_gain_db

ROVER = Pose(0.0, 0.0, 0.0, 1.5)


def test_free_profile_reads_free_space_exactly():
    link = Link(load_profile("free"), ROVER, np.random.default_rng(0))
    pose = Pose(1.0, 60.0, 80.0, 41.5)
    st = link.state(pose)
    assert st.distance_m == pytest.approx(np.sqrt(60 ** 2 + 80 ** 2 + 40 ** 2))
    assert st.signal_db == pytest.approx(REF_POWER_DB + free_space_gain_db(st.distance_m, 3.4e9))
    m = link.measure(pose)
    assert m["power_db"] == pytest.approx(st.signal_db, abs=1e-6)
    assert m["quality_db"] == pytest.approx(20 * np.log10(4095), abs=1e-6) and m["locked"]
    # IQ: the gain is exactly the free-space amplitude
    y = link.apply_iq(np.ones(1000, np.complex64), pose, pose.at(1.0 + 1000 / 2e6))
    assert np.abs(y).mean() == pytest.approx(10 ** (free_space_gain_db(st.distance_m, 3.4e9) / 20), rel=1e-4)


def test_seed_reproduces_and_seeds_differ():
    prof = load_profile("testbed")
    poses = [Pose(0.0328 * k, 50.0 + 0.3 * k, 30.0, 30.0, ve_mps=9.0) for k in range(1, 300)]
    a = Link(prof, ROVER, np.random.default_rng(42)).measure_many(poses)
    b = Link(prof, ROVER, np.random.default_rng(42)).measure_many(poses)
    c = Link(prof, ROVER, np.random.default_rng(43)).measure_many(poses)
    assert np.array_equal(a["power_db"], b["power_db"]) and np.array_equal(a["quality_db"], b["quality_db"])
    assert not np.array_equal(a["power_db"], c["power_db"])
    # measure() one period at a time gives the same geometry and signal as the batch
    link = Link(prof, ROVER, np.random.default_rng(42))
    singles = [link.state(p).signal_db for p in poses[:20]]
    np.testing.assert_allclose(singles, a["signal_db"][:20], atol=1e-9)


def test_testbed_overhead_null_and_low_elevation_loss():
    """The fitted testbed has its strongest median signal at mid elevations (noiseless signal, 30 seeds)."""
    prof = load_profile("testbed").replace(fading={"enabled": False}, dropout={"rate_hz": 0.0, "rate_per_mps": 0.0})

    def median_signal(east, up):
        vals = [Link(prof, ROVER, np.random.default_rng(s)).state(Pose(1.0, east, 0.0, up)).signal_db for s in range(30)]
        return float(np.median(vals))

    # same 3-D distance (~60 m) at 5, 40 and 88 degrees
    low, mid, top = median_signal(59.8, 6.7), median_signal(46.0, 40.0), median_signal(2.1, 61.4)
    assert mid > low + 5 and mid > top + 5


def test_iq_chunked_equals_one_shot():
    prof = load_profile("testbed").replace(impairments={"clock_ppm": 2.0, "cfo_hz": 150.0, "clip_level": 0.5})
    rng = np.random.default_rng(9)
    x = (0.3 * (rng.standard_normal(4 * 65536) + 1j * rng.standard_normal(4 * 65536))).astype(np.complex64)
    start, end = Pose(0.0, 50.0, 0.0, 30.0, ve_mps=8.0), None
    end = start.at(x.size / 2e6)
    one = Link(prof, ROVER, np.random.default_rng(1)).apply_iq(x, start, end)
    link = Link(prof, ROVER, np.random.default_rng(1))
    parts, t = [], 0
    for cut in (65536, 2 * 65536, 3 * 65536, 4 * 65536):  # chunk edges on the gain grid
        parts.append(link.apply_iq(x[t:cut], start.at(t / 2e6), start.at(cut / 2e6)))
        t = cut
    np.testing.assert_allclose(np.concatenate(parts), one, atol=1e-6 * np.abs(one).max() + 1e-9)
    assert one.dtype == np.complex64


def test_iq_input_validation():
    link = Link(load_profile("free"), ROVER, np.random.default_rng(0))
    p = Pose(0.0, 10.0, 0.0, 10.0)
    with pytest.raises(InputError, match="1-D"):
        link.apply_iq(np.ones((2, 2), np.complex64), p, p)
    with pytest.raises(InputError, match="complex"):
        link.apply_iq(np.ones(4), p, p)
    assert link.apply_iq(np.zeros(0, np.complex64), p, p).size == 0
    with pytest.raises(ConfigError, match="Generator"):
        Link(load_profile("free"), ROVER, 42)


def test_thermal_noise_is_ktb_plus_nf():
    prof = load_profile("free").replace(noise={"enabled": True, "noise_figure_db": 7.0}, link={"iq_scale_db": 100.0})
    link = Link(prof, ROVER, np.random.default_rng(0))
    expected = -173.98 + 10 * np.log10(2e6) + 7.0 + 100.0
    assert link.iq_noise_db == pytest.approx(expected, abs=0.02)
    y = link.apply_iq(np.zeros(200_000, np.complex64), Pose(0, 1e4, 0, 1), Pose(0.1, 1e4, 0, 1))
    assert 10 * np.log10(np.mean(np.abs(y) ** 2)) == pytest.approx(expected, abs=0.05)  # 2e5 samples: +-0.02 dB


def test_loss_of_lock_is_one_process_for_both_fidelities():
    """The receiver's loss-of-lock state is a function of the sounder period: visiting the periods
    one by one (like measure) or a block at a time (like apply_iq) gives the same losses, and
    the IQ path applies them (track_iq) or not."""
    prof = load_profile("testbed").replace(receiver={"track_level_db": 5.0, "track_width_db": 3.0})
    levels = np.linspace(-10.0, 20.0, 300)
    periods = np.arange(300)
    one = Link(prof, ROVER, np.random.default_rng(4)).tracking_loss_db(periods, levels)
    link = Link(prof, ROVER, np.random.default_rng(4))
    parts = [link.tracking_loss_db(periods[a:a + 7], levels[a:a + 7]) for a in range(0, 300, 7)]
    np.testing.assert_array_equal(np.concatenate(parts), one)
    off = one > 0
    assert off[:100].mean() > off[-100:].mean() + 0.3  # weak signal: off lock more often
    assert np.all(one <= prof.receiver.track_depth_db)
    # the IQ path: on a steady link (nothing else random), loss of lock is the only attenuation
    pose0 = Pose(0.0, 60.0, 0.0, 30.0)
    quiet = {"noise": {"enabled": False}, "fading": {"enabled": False}, "shadowing": {"sigma_db": 0.0},
             "dropout": {"rate_hz": 0.0, "rate_per_mps": 0.0}, "link": {"tx_level_sigma_db": 0.0}}
    level = Link(prof.replace(**quiet), ROVER, np.random.default_rng(5)).state(pose0).signal_db
    prof_on = prof.replace(**quiet, receiver={"track_level_db": level, "track_width_db": 1.0, "track_hold_s": 0.1,
                                              "off_lock": "attenuate"})
    prof_off = prof_on.replace(receiver={"track_iq": False})
    x = np.ones(65520 * 40, dtype=np.complex64)
    y_on = Link(prof_on, ROVER, np.random.default_rng(5)).apply_iq(x, pose0, pose0.at(x.size / 2e6))
    y_off = Link(prof_off, ROVER, np.random.default_rng(5)).apply_iq(x, pose0, pose0.at(x.size / 2e6))
    ratio_db = 20 * np.log10(np.abs(y_on[1::4096]) / np.abs(y_off[1::4096]))
    assert ratio_db.max() < 1e-6 and 0.2 < np.mean(ratio_db < -0.5) < 0.8, ratio_db
    # decorrelating, the same periods go off lock but keep their energy: the coherent gain drops as
    # above and the rest comes back as noise (per period, the mean power within 0.5 dB: 65,520
    # samples of noise per period, its sampling spread ~0.02 dB)
    y_dec = Link(prof_on.replace(receiver={"off_lock": "decorrelate"}), ROVER,
                 np.random.default_rng(5)).apply_iq(x, pose0, pose0.at(x.size / 2e6))
    per_dec = np.mean(np.abs(y_dec.reshape(40, -1)) ** 2, axis=1)
    per_ref = np.mean(np.abs(y_off.reshape(40, -1)) ** 2, axis=1)
    np.testing.assert_allclose(10 * np.log10(per_dec / per_ref), 0.0, atol=0.5)
    coherent_db = 20 * np.log10(np.abs(np.mean(y_dec.reshape(40, -1), axis=1)) / np.abs(np.mean(y_off.reshape(40, -1), axis=1)))
    assert 0.2 < np.mean(coherent_db < -0.5) < 0.8, coherent_db  # off lock: the coherent part is gone


def test_geometry_grid_mode_follows_the_exact_mode():
    """apply_iq with the geometry on a 0.1-s grid against the exact (per-block) evaluation, for a
    UAV flying straight at 8 m/s with every random part off: the gains agree within 0.05 dB
    (median) and 1 dB (worst sample: the two-ray interference moves fastest), chunked or not;
    a bad step is refused."""
    from channel.link import GEOMETRY_STEP_S

    quiet = {"noise": {"enabled": False}, "fading": {"enabled": False}, "shadowing": {"sigma_db": 0.0},
             "dropout": {"rate_hz": 0.0, "rate_per_mps": 0.0}, "link": {"tx_level_sigma_db": 0.0},
             "receiver": {"track_level_db": -200.0}}
    prof = load_profile("testbed").replace(**quiet)
    x = np.ones(16 * 65536, dtype=np.complex64)
    start = Pose(0.0, 40.0, 10.0, 30.0, 1.0, -3.0, 80.0, ve_mps=8.0, vn_mps=1.0)
    out = {}
    for step in (0.0, GEOMETRY_STEP_S):
        link = Link(prof, ROVER, np.random.default_rng(3), geometry_step_s=step)
        parts = [link.apply_iq(x[a:a + 65536], start.at(a / 2e6), start.at((a + 65536) / 2e6))
                 for a in range(0, x.size, 65536)]
        out[step] = 20 * np.log10(np.abs(np.concatenate(parts)))
    diff = np.abs(out[GEOMETRY_STEP_S] - out[0.0])
    assert np.median(diff) < 0.05 and diff.max() < 1.0, (np.median(diff), diff.max())
    with pytest.raises(ConfigError, match="geometry_step_s"):
        Link(prof, ROVER, np.random.default_rng(3), geometry_step_s=-1.0)


@pytest.mark.parametrize("geometry_step_s", [0.0, 0.1])
def test_iq_kernel_path_equals_numpy_path(geometry_step_s):
    """apply_iq with its gain grid from the numba kernels (the default) against the plain-numpy
    path (``use_kernels = False``), same seed, every effect on, a moving, climbing, turning UAV,
    in uneven chunks: the outputs agree within float32 rounding (1e-6 of full scale)."""
    prof = load_profile("testbed").replace(impairments={"clock_ppm": 20.0, "cfo_hz": 1500.0, "clip_level": 0.9})
    rng = np.random.default_rng(11)
    x = (0.3 * (rng.standard_normal(300_000) + 1j * rng.standard_normal(300_000))).astype(np.complex64)
    fast = Link(prof, ROVER, np.random.default_rng(2), geometry_step_s=geometry_step_s)
    slow = Link(prof, ROVER, np.random.default_rng(2), geometry_step_s=geometry_step_s)
    slow.use_kernels = False

    def pose(t):
        return Pose(t, 20.0 + 8.0 * t, 10.0 + 2.0 * t, 30.0 + 5.0 * t, 2.0, -3.0, (45.0 + 90.0 * t) % 360.0,
                    8.0, 2.0, 5.0)

    outs = {id(fast): [], id(slow): []}
    t = 0
    for cut in (1, 4097, 16384, 16385, 82000, 150_000, 300_000):
        for link in (fast, slow):
            outs[id(link)].append(link.apply_iq(x[t:cut], pose(t / 2e6), pose(cut / 2e6)))
        t = cut
    got, want = np.concatenate(outs[id(fast)]), np.concatenate(outs[id(slow)])
    assert got.dtype == np.complex64
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 * np.abs(want).max())
