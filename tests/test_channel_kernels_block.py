"""channel/_kernels_block.py (one numba call per apply_iq block) against Link's plain-numpy path
(``use_kernels = False``), which generates the gain grid step by step in numpy and Python: random
block lengths and profiles, edge cases, chunked against one shot, and a seed bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from channel import Link, Pose, load_profile
from channel import _kernels as K
from channel import _kernels_block as KB

ROVER = Pose(0.0, 3.0, -4.0, 1.5)
EVERY = {"impairments": {"clock_ppm": 20.0, "cfo_hz": 1500.0, "clip_level": 0.9}}


def _profiles():
    tb = load_profile("testbed")
    return {
        "testbed-every-effect": tb.replace(**EVERY),
        "free": load_profile("free"),
        "twin2023": load_profile("twin2023"),
        "no-noise-no-fading": tb.replace(noise={"enabled": False}, fading={"enabled": False}, **EVERY),
        "fast-dropouts-turns": tb.replace(dropout={"rate_hz": 5.0, "rate_per_dps": 0.2, "mean_duration_s": 0.01},
                                          receiver={"track_hold_s": 0.0, "overhead_elevation_deg": (),
                                                    "overhead_unlock": ()}, **EVERY),
    }


def _pose(t):
    return Pose(t, 20.0 + 8.0 * t, 10.0 + 2.0 * t, 30.0 + 5.0 * t, 2.0, -3.0, (45.0 + 90.0 * t) % 360.0, 8.0, 2.0, 5.0)


def _pair(prof, seed=2, geometry_step_s=0.0):
    fast = Link(prof, ROVER, np.random.default_rng(seed), geometry_step_s=geometry_step_s)
    slow = Link(prof, ROVER, np.random.default_rng(seed), geometry_step_s=geometry_step_s)
    slow.use_kernels = False
    return fast, slow


@pytest.mark.parametrize("name", list(_profiles()))
@pytest.mark.parametrize("geometry_step_s", [0.0, 0.1])
def test_block_kernel_equals_numpy_path(rng, name, geometry_step_s):
    """Random block lengths (1 sample, off every grid, several sounder periods): the IQ agrees
    within float32 rounding (1e-6 of full scale), the streaming state within 1e-9."""
    fast, slow = _pair(_profiles()[name], geometry_step_s=geometry_step_s)
    lengths = [1, 255, 16384, 8193, 70000, 3, 65536, 131072]
    x = (0.3 * (rng.standard_normal(sum(lengths)) + 1j * rng.standard_normal(sum(lengths)))).astype(np.complex64)
    t, got, want = 0, [], []
    for n in lengths:
        a, b = _pose(t / 2e6), _pose((t + n) / 2e6)
        got.append(fast.apply_iq(x[t:t + n], a, b))
        want.append(slow.apply_iq(x[t:t + n], a, b))
        t += n
    got, want = np.concatenate(got), np.concatenate(want)
    assert got.dtype == np.complex64 and np.isfinite(got).all()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 * np.abs(want).max())
    np.testing.assert_allclose(fast._st, slow._st, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(fast._track_st, slow._track_st)
    np.testing.assert_array_equal(fast.dropout.state, slow.dropout.state)


def test_block_kernel_seed_reproduces_bit_for_bit_and_chunks_equal_one_shot(rng):
    """Two links from one seed give identical IQ; blocks cut on the gain grid equal one block."""
    prof = _profiles()["testbed-every-effect"]
    x = (0.3 * (rng.standard_normal(4 * 16384) + 1j * rng.standard_normal(4 * 16384))).astype(np.complex64)
    runs = []
    for _ in range(2):
        link = Link(prof, ROVER, np.random.default_rng(8))
        runs.append(np.concatenate([link.apply_iq(x[a:a + 16384], _pose(a / 2e6), _pose((a + 16384) / 2e6))
                                    for a in range(0, x.size, 16384)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    straight = {"impairments": EVERY["impairments"]}
    prof = load_profile("testbed").replace(**straight)
    start = Pose(0.0, 50.0, 0.0, 30.0, ve_mps=8.0)  # constant velocity: the chunks' poses lie on one line
    one = Link(prof, ROVER, np.random.default_rng(1)).apply_iq(x, start, start.at(x.size / 2e6))
    link = Link(prof, ROVER, np.random.default_rng(1))
    parts = [link.apply_iq(x[a:a + 16384], start.at(a / 2e6), start.at((a + 16384) / 2e6))
             for a in range(0, x.size, 16384)]
    np.testing.assert_allclose(np.concatenate(parts), one, atol=1e-6 * np.abs(one).max())


def test_block_kernel_refuses_missing_draws_without_touching_state():
    """Called with the dropout candidates or the tracking draws short (what Link draws ahead of
    every block), the kernel reports it (``STATUS``) and leaves the link's state as it was."""
    prof = _profiles()["fast-dropouts-turns"]
    link = Link(prof, ROVER, np.random.default_rng(3))
    x = np.ones(20000, dtype=np.complex64)
    link.apply_iq(x, _pose(0.0), _pose(0.01))
    args = list(link._block_call(x.size, _pose(1.0), _pose(1.01)))  # sounder period 30: track draws [:, :1] short
    st = link._st.copy()
    out = np.empty_like(x)
    short_drop = args.copy()
    short_drop[-3] = link.dropout.state.copy()  # (..., candidates, dropout state, track draws, track state)
    short_drop[-3][3] = 0.0  # the first undrawn candidate starts before the block
    short_drop[-3][1] = short_drop[-3][0]
    assert KB.iq_apply_block(x, out, *short_drop, link.noise_seed, link._clock_ring) == 1
    np.testing.assert_array_equal(link._st, st)
    short_track = args.copy()
    short_track[-2] = np.ascontiguousarray(link._track_u[:, :1])
    assert KB.iq_apply_block(x, out, *short_track, link.noise_seed, link._clock_ring) == 2
    np.testing.assert_array_equal(link._st, st)
    assert KB.iq_apply_block(x, out, *args, link.noise_seed, link._clock_ring) == 0 and np.isfinite(out).all()


def test_apply_channel_rot_equals_apply_channel_kernel(rng):
    """The table-taking kernel (what the block kernel calls) is the per-call kernel, bit for bit."""
    n = 5000
    x = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
    gre, gim = rng.standard_normal(n // 64 + 2), rng.standard_normal(n // 64 + 2)
    sigma = rng.uniform(0.0, 0.1, n // 64 + 1)
    outs = []
    for rot in (False, True):
        state = np.array([0.4, 2.0])
        ring = np.zeros(256, np.complex64)
        out = np.empty_like(x)
        if rot:
            rr, ri = np.empty(64), np.empty(64)
            K.phasor_table(64, 0.02, rr, ri)
            K.apply_channel_rot(x, out, state, ring, gre, gim, 64, -1e-3, 0.02, rr, ri, sigma, np.uint64(3),
                                np.uint64(9), 2.0)
        else:
            K.apply_channel_kernel(x, out, state, ring, gre, gim, 64, -1e-3, 0.02, sigma, np.uint64(3), np.uint64(9),
                                   2.0)
        outs.append((out, state, ring))
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a, b)
