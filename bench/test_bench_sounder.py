"""Sounder throughput with pytest-benchmark, and the targets as ratios measured in the same run.

Targets (issue #2): the fast receiver sustains >= 30x the GNU Radio AERPAW chain's throughput on
the same input (the issue's ~170 MS/s on the 2-core reference machine is that ratio with a 5-6 MS/s
chain; only the ratio is asserted); the faithful receiver >= 3x it; the receiver keeps up with real
time. The ratio tests time both sides here, best of ``ROUNDS`` short runs each, so a busy machine
slows both alike; the real-time checks are ratios to the sample rate (real-time factors).
"""

from __future__ import annotations

import numpy as np

from sounder.benchmark import (
    _time_gr, _time_rx_aerpaw, _time_rx_fast, _time_scipy, _time_search, _time_tx, scipy_baseline,
)
from sounder.rx_aerpaw import AerpawReceiver
from sounder.rx_fast import FastReceiver
from sounder.tx import Transmitter

__all__: list[str] = []

CHUNK = 1 << 20
ROUNDS = 5  # timed runs per item; the best is compared (the machine is shared)


def _msps(inp, seconds: float) -> float:
    return (inp.iq.size - inp.warm) / seconds / 1e6


def _best(runs) -> tuple[float, float]:
    """(best wall-clock seconds, best CPU seconds) of a list of ``Timing``."""
    runs = list(runs)
    return min(r.wall_s for r in runs), min(r.cpu_s for r in runs)


def _feed(rx, iq) -> int:
    count = 0
    for i in range(0, iq.size, CHUNK):
        count += len(rx.process(iq[i: i + CHUNK]))
    return count


# ---- pytest-benchmark records ---------------------------------------------------------------------------
def test_bench_rx_fast_tracking(benchmark, bench_input):
    def setup():
        rx = FastReceiver(bench_input.config)
        rx.process(bench_input.iq[: bench_input.warm])
        return (rx, bench_input.iq[bench_input.warm:]), {}

    periods = benchmark.pedantic(_feed, setup=setup, rounds=ROUNDS)
    assert periods >= 25


def test_bench_rx_fast_tracking_low_snr(benchmark, low_snr_input):
    def setup():
        rx = FastReceiver(low_snr_input.config)
        rx.process(low_snr_input.iq[: low_snr_input.warm])
        return (rx, low_snr_input.iq[low_snr_input.warm:]), {}

    periods = benchmark.pedantic(_feed, setup=setup, rounds=ROUNDS)
    assert periods >= 25


def test_bench_rx_aerpaw(benchmark, bench_input):
    def setup():
        return (AerpawReceiver(bench_input.config), bench_input.iq[bench_input.warm:]), {}

    periods = benchmark.pedantic(_feed, setup=setup, rounds=3)
    assert periods >= 25


def test_bench_tx(benchmark, bench_input):
    tx = Transmitter(bench_input.config)
    out = benchmark(tx.generate, bench_input.iq.size)
    assert out.size == bench_input.iq.size


def test_bench_scipy_baseline(benchmark, bench_input):
    peaks = benchmark.pedantic(scipy_baseline, args=(bench_input.iq[bench_input.warm:], bench_input.config),
                               rounds=3)
    assert np.all(peaks > 0)


# ---- targets as same-run ratios -----------------------------------------------------------------------
# Ratios are of samples per CPU-second (the process's CPU time, all threads: GNU Radio runs one
# per block), which other processes on the shared machine disturb least; the wall-clock ratio is
# printed beside it.
def test_fast_over_faithful_and_scipy(bench_input):
    fast = _best(_time_rx_fast(bench_input, CHUNK) for _ in range(ROUNDS))
    faithful = _best(_time_rx_aerpaw(bench_input, CHUNK) for _ in range(3))
    scipy = _best(_time_scipy(bench_input) for _ in range(3))
    print(f"wall: fast {_msps(bench_input, fast[0]):.1f} MS/s, faithful {_msps(bench_input, faithful[0]):.1f}, "
          f"scipy {_msps(bench_input, scipy[0]):.1f}")
    # no issue target: the fast receiver's margins over the faithful one and the textbook scipy receiver
    assert faithful[1] >= 5 * fast[1]
    assert scipy[1] >= 3 * fast[1]


def test_fast_over_gnuradio(bench_input, low_snr_input, gnuradio):
    gr = _best(_time_gr(bench_input, ROUNDS))
    fast = _best(_time_rx_fast(bench_input, CHUNK) for _ in range(ROUNDS))
    fast_low = _best(_time_rx_fast(low_snr_input, CHUNK) for _ in range(ROUNDS))
    print(f"per CPU-second: fast {_msps(bench_input, fast[1]):.1f} MS/s "
          f"(low SNR {_msps(low_snr_input, fast_low[1]):.1f}),"
          f" GNU Radio {_msps(bench_input, gr[1]):.1f} MS/s: {gr[1] / fast[1]:.1f}x; wall clock {gr[0] / fast[0]:.1f}x")
    # issue #2: fast >= 30x GNU Radio's AERPAW chain (the issue's ~170 MS/s is not asserted: it assumed a 5-6
    # MS/s chain on the reference machine; 30x of the chain measured in this run is the machine-independent form)
    assert gr[1] >= 30 * fast[1]
    assert gr[1] >= 20 * fast_low[1]  # no issue target: the low-SNR margin


def test_faithful_over_gnuradio(bench_input, gnuradio):
    gr = _best(_time_gr(bench_input, 3))
    faithful = _best(_time_rx_aerpaw(bench_input, CHUNK) for _ in range(3))
    print(f"per CPU-second: faithful {_msps(bench_input, faithful[1]):.1f} MS/s, GNU Radio "
          f"{_msps(bench_input, gr[1]):.1f} MS/s: {gr[1] / faithful[1]:.1f}x; wall clock {gr[0] / faithful[0]:.1f}x")
    assert gr[1] >= 3 * faithful[1]  # issue #2: the faithful receiver >= 3x GNU Radio


# ---- against the real-time rate ------------------------------------------------------------------------
# Issue #2's sounder keeps up with real time: a 4095-chip period at 2 MS/s lasts 32.76 ms. The baseline is
# the sample rate itself, so each check is a real-time factor: samples processed per CPU-second over the
# sample rate (equivalently, a period's duration over the CPU it costs), a ratio, not a wall-clock bound.
TX_REALTIME_FACTOR = 50.0  # the transmitter's margin over real time (this file's; the issue asks for >= 1)
SEARCH_REALTIME_FACTOR = 1.0  # acquisition on noise: issue #2's real time, no margin


def test_tx_is_far_faster_than_real_time(bench_input):
    cfg = bench_input.config
    _, cpu = _best(_time_tx(cfg, bench_input.iq.size, CHUNK) for _ in range(3))
    tx_realtime_factor = bench_input.iq.size / cpu / cfg.sample_rate_hz
    print(f"transmitter: {tx_realtime_factor:.0f}x real time per CPU-second at {cfg.sample_rate_hz / 1e6:g} MS/s")
    # issue #2's real time, with the transmitter's 50x margin: samples per CPU-second / sample rate
    assert tx_realtime_factor >= TX_REALTIME_FACTOR


def test_acquisition_keeps_up_with_real_time(bench_input):
    """Searching on noise alone costs less CPU per period than the period lasts (32.76 ms)."""
    cfg = bench_input.config
    per_period = min(_time_search(cfg, 4).cpu_s for _ in range(2))
    search_realtime_factor = cfg.period_s / per_period  # = samples per CPU-second / sample rate
    print(f"acquisition on noise: {1e3 * per_period:.1f} ms CPU per {1e3 * cfg.period_s:.2f} ms period, "
          f"{search_realtime_factor:.1f}x real time")
    # issue #2: the receiver keeps up with real time while it searches (factor >= 1)
    assert search_realtime_factor >= SEARCH_REALTIME_FACTOR
