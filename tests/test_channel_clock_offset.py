"""The sample-clock offset through ``Link.apply_iq``: the delay accumulates (a drift of
``clock_ppm`` x 1e-6 samples per sample, past whole samples, across blocks), a negative offset
starts at the ring's wrap, and a link without one keeps the two-sample ring of a fractional delay."""

from __future__ import annotations

import numpy as np
import pytest

from channel import Link, Pose, load_profile
from channel.link import CLOCK_RING
from tests.test_channel_kernels import _lag_samples, _smooth_noise

__all__: list[str] = []

TX = Pose(0.0, 0.0, 0.0, 1.5)
RX = Pose(0.0, 80.0, 30.0, 40.0)  # still: the gain is constant, the lag is the clock's alone


def _stream(ppm: float, x: np.ndarray, block: int = 16_384) -> tuple[Link, np.ndarray]:
    link = Link(load_profile("free").replace(impairments={"clock_ppm": ppm}), TX, np.random.default_rng(3))
    fs = link.sounder.sample_rate_hz
    out = np.empty_like(x)
    for a in range(0, x.size, block):
        b = min(a + block, x.size)
        start, end = (Pose(t, RX.east_m, RX.north_m, RX.up_m) for t in (a / fs, b / fs))
        out[a:b] = link.apply_iq(x[a:b], start, end)
    return link, out


def test_positive_offset_drifts_past_whole_samples(rng: np.random.Generator) -> None:
    """100 ppm at 2 MS/s: the lag grows by 200 samples a second (tolerance 0.05 samples)."""
    x = _smooth_noise(rng, 600_000)
    link, y = _stream(100.0, x)
    assert link._clock_ring.size == CLOCK_RING
    for centre in (100_000, 300_000, 500_000):
        assert _lag_samples(y, x, centre, max_lag=80) == pytest.approx(centre * 1e-4, abs=0.05)


def test_negative_offset_starts_at_the_wrap(rng: np.random.Generator) -> None:
    """-100 ppm: the stream starts CLOCK_RING - 2 samples late (zeros before it) and catches up at
    200 samples a second."""
    x = _smooth_noise(rng, 300_000)
    _, y = _stream(-100.0, x)
    assert np.all(y[:CLOCK_RING - 10] == 0) and np.any(y[CLOCK_RING:CLOCK_RING + 100] != 0)
    wrap = CLOCK_RING - 2.0
    for centre in (150_000, 250_000):
        want = wrap - (centre + 1) * 1e-4
        e = int(round(want))  # measured against the input delayed by its whole part
        got = e + _lag_samples(y, np.concatenate([np.zeros(e, x.dtype), x[:-e]]), centre, half=1024, max_lag=8)
        assert got == pytest.approx(want, abs=0.05)


def test_no_offset_keeps_a_two_sample_ring(rng: np.random.Generator) -> None:
    x = _smooth_noise(rng, 40_000)
    link, y = _stream(0.0, x)
    assert link._clock_ring.size == 2
    assert _lag_samples(y, x, 20_000) == pytest.approx(0.0, abs=0.02)
