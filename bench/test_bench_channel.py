"""Throughput of the channel's IQ fidelity (pytest-benchmark), with a numpy baseline in the same run.

Run: ``python -m pytest -q bench/test_bench_channel.py`` (add ``--benchmark-only``). Every IQ
effect is on: per-segment complex gain (path loss, patterns, ground, shadowing, fading), carrier
offset plus Doppler, sample-clock offset (fractional delay), thermal noise and clipping. The
target is >= 100 MS/s per link on one core (GNU Radio's ``channel_model`` does about 17 MS/s).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from channel import Link, Pose, load_profile
from channel import _kernels as K
from tests.test_channel_kernels import ref_apply

N = 1 << 20
SIGMA = np.full(N // 256 + 1, 1e-4)  # noise per grid segment


def _case(rng):
    x = (0.3 * (rng.standard_normal(N) + 1j * rng.standard_normal(N))).astype(np.complex64)
    k = N // 256 + 2
    return x, 1e-3 * rng.standard_normal(k), 1e-3 * rng.standard_normal(k)


def _numpy_seconds(x, gre, gim) -> float:
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        ref_apply(x, np.array([0.2, 0.0, 0.0, 0.0]), gre, gim, 256, 1e-6, 1e-3, SIGMA, 7, 0, 0.05)
        best = min(best, time.perf_counter() - t0)
    return best


def test_bench_apply_kernel_every_effect(benchmark):
    rng = np.random.default_rng(1)
    x, gre, gim = _case(rng)
    out = np.empty_like(x)
    state = np.array([0.2, 0.0, 0.0, 0.0])

    def run():
        K.apply_channel_kernel(x, out, state, gre, gim, 256, 1e-6, 1e-3, SIGMA, np.uint64(7), np.uint64(0), 0.05)

    run()  # compile outside the timing
    benchmark.pedantic(run, rounds=20, iterations=1, warmup_rounds=2)
    kernel_s = benchmark.stats.stats.min
    numpy_s = _numpy_seconds(x, gre, gim)
    benchmark.extra_info.update(samples=N, kernel_msps=N / kernel_s / 1e6, numpy_msps=N / numpy_s / 1e6,
                                speedup_vs_numpy=numpy_s / kernel_s)
    assert numpy_s / kernel_s > 1.0


def test_bench_link_apply_iq_testbed(benchmark):
    """The whole public path: generating the gain grid for the block, then the kernel."""
    rng = np.random.default_rng(2)
    link = Link(load_profile("testbed"), Pose(0.0, 0.0, 0.0, 1.5), rng)
    block = 65_520
    x = (0.3 * (rng.standard_normal(block) + 1j * rng.standard_normal(block))).astype(np.complex64)
    t = [0.0]

    def run():
        a = Pose(t[0], 80.0 + t[0], 40.0, 30.0, 2.0, -3.0, 45.0, 8.0, 0.0, 0.0)
        t[0] += block / 2e6
        b = Pose(t[0], 80.0 + t[0], 40.0, 30.0, 2.0, -3.0, 45.0, 8.0, 0.0, 0.0)
        link.apply_iq(x, a, b)

    run()
    benchmark.pedantic(run, rounds=30, iterations=1, warmup_rounds=2)
    benchmark.extra_info.update(samples=block, msps=block / benchmark.stats.stats.min / 1e6)
