"""Throughput of the channel's IQ fidelity (pytest-benchmark), with baselines measured in the same run.

Run: ``python -m pytest -q -s bench/test_bench_channel.py`` (add ``--benchmark-only``), or
``python bench/test_bench_channel.py`` for the JSON figures alone. Every IQ effect is on:
per-segment complex gain (path loss, measured patterns with attitude, two-ray ground, airframe,
shadowing, Rician fading with Doppler, dropouts, the receiver's loss of lock), carrier offset
plus Doppler, sample-clock offset (fractional delay), thermal noise and clipping.

Baselines: a plain numpy reference of the kernel, and GNU Radio's ``channels.channel_model``
(noise, frequency offset, timing offset, one tap) run by Debian's python as a separate process
(``tests/peers.py``). Rates are samples per CPU-second of the process (``time.process_time``), so
other load on the machine slows wall clock but not the figures much; the ratio to GNU Radio is
the machine-independent number. The target is >= 100 MS/s per link on one core at the channel
emulator's default block (``channel.emulator.EmulatorConfig.block``, 16384 samples), in the
default exact mode: one numba call per block (``channel._kernels_block``) generates the gain grid
and applies it.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

if __name__ == "__main__":  # run as a script: make the repository's tests/ importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from channel import Link, Pose, load_profile
from channel import _kernels as K
from channel.link import CLOCK_RING
from channel.emulator import EmulatorConfig
from tests.test_channel_kernels import ref_apply

__all__: list[str] = []

N = 1 << 20
EMULATOR_BLOCK = EmulatorConfig.block  # the block `foxhunt channel serve` processes by default
SIGMA = np.full(N // 256 + 1, 1e-4)  # noise per grid segment


def _case(rng):
    x = (0.3 * (rng.standard_normal(N) + 1j * rng.standard_normal(N))).astype(np.complex64)
    k = N // 256 + 2
    return x, 1e-3 * rng.standard_normal(k), 1e-3 * rng.standard_normal(k)


def _numpy_seconds(x, gre, gim) -> float:
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        ref_apply(x, np.array([0.2, 0.0]), gre, gim, 256, 1e-6, 1e-3, SIGMA, 7, 0, 0.05)
        best = min(best, time.perf_counter() - t0)
    return best


def test_bench_apply_kernel_every_effect(benchmark):
    rng = np.random.default_rng(1)
    x, gre, gim = _case(rng)
    out = np.empty_like(x)
    state = np.array([0.2, 0.0])
    ring = np.zeros(CLOCK_RING, np.complex64)  # a link with a sample-clock offset (1 ppm here) keeps this ring

    def run():
        K.apply_channel_kernel(x, out, state, ring, gre, gim, 256, 1e-6, 1e-3, SIGMA, np.uint64(7), np.uint64(0), 0.05)

    run()  # compile outside the timing
    benchmark.pedantic(run, rounds=20, iterations=1, warmup_rounds=2)
    kernel_s = benchmark.stats.stats.min
    numpy_s = _numpy_seconds(x, gre, gim)
    benchmark.extra_info.update(samples=N, kernel_msps=N / kernel_s / 1e6, numpy_msps=N / numpy_s / 1e6,
                                speedup_vs_numpy=numpy_s / kernel_s)
    assert numpy_s / kernel_s > 1.0


# The >= 100 MS/s per link target as a same-run ratio: on the reference machine (README, "Throughput",
# ``python bench/test_bench_channel.py``) the plain-numpy gain grid path (``use_kernels = False``) ran 54 MS/s
# per CPU-second at 65,536 samples, so 100 MS/s there is 100 / 54 = 1.85x that path, timed here on the same block
# (the README's rows use every_effect_profile(), this test plain ``testbed``: its numpy path ran 48 MS/cpu-s here).
LINK_TARGET_MSPS = 100.0
NUMPY_PATH_REFERENCE_MSPS = 54.0
LINK_OVER_NUMPY_PATH_MIN = LINK_TARGET_MSPS / NUMPY_PATH_REFERENCE_MSPS


def _testbed_link_run(block: int, use_kernels: bool):
    """``Link.apply_iq`` on ``testbed``, one block per call along a moving UAV's track (a fresh link)."""
    rng = np.random.default_rng(2)
    link = Link(load_profile("testbed"), Pose(0.0, 0.0, 0.0, 1.5), rng)
    link.use_kernels = use_kernels
    x = (0.3 * (rng.standard_normal(block) + 1j * rng.standard_normal(block))).astype(np.complex64)
    t = [0.0]

    def run():
        a = Pose(t[0], 80.0 + t[0], 40.0, 30.0, 2.0, -3.0, 45.0, 8.0, 0.0, 0.0)
        t[0] += block / 2e6
        b = Pose(t[0], 80.0 + t[0], 40.0, 30.0, 2.0, -3.0, 45.0, 8.0, 0.0, 0.0)
        link.apply_iq(x, a, b)

    run()  # compile outside the timing
    return run


def _best_cpu_s(run, rounds: int) -> float:
    best = np.inf
    for _ in range(rounds):
        c0 = time.process_time()
        run()
        best = min(best, time.process_time() - c0)
    return best


def test_bench_link_apply_iq_testbed(benchmark):
    """The whole public path: generating the gain grid for the block, then the kernel; against the same
    link with the plain-numpy gain grid (``use_kernels = False``), timed here on the same block."""
    block = 65_520
    run = _testbed_link_run(block, True)
    benchmark.pedantic(run, rounds=30, iterations=1, warmup_rounds=2)
    numpy_run = _testbed_link_run(block, False)
    kernel_cpu_s = _best_cpu_s(run, 10)  # per CPU-second, as the README's figures
    numpy_cpu_s = _best_cpu_s(numpy_run, 10)
    ratio = numpy_cpu_s / kernel_cpu_s
    benchmark.extra_info.update(samples=block, msps=block / benchmark.stats.stats.min / 1e6,
                                cpu_msps=block / kernel_cpu_s / 1e6, numpy_path_cpu_msps=block / numpy_cpu_s / 1e6,
                                speedup_vs_numpy_path=ratio)
    print(f"\napply_iq testbed {block}: {block / kernel_cpu_s / 1e6:.0f} MS/cpu-s, numpy gain grid "
          f"{block / numpy_cpu_s / 1e6:.0f} MS/cpu-s: {ratio:.2f}x (target {LINK_OVER_NUMPY_PATH_MIN:.2f}x)")
    # >= 100 MS/s per link (README "channel throughput" target), as a ratio to the numpy path in this run
    assert ratio >= LINK_OVER_NUMPY_PATH_MIN, (
        f"the kernel path is {ratio:.2f}x the plain-numpy path, below {LINK_OVER_NUMPY_PATH_MIN:.2f}x "
        f"({LINK_TARGET_MSPS:.0f} MS/s where that path runs {NUMPY_PATH_REFERENCE_MSPS:.0f})")


GR_SAMPLES = 1 << 23
GR_SCRIPT = """
import json, sys, time
import numpy as np
from gnuradio import gr, blocks, channels
n = int(sys.argv[1])
rng = np.random.default_rng(1)
vec = (0.3 * (rng.standard_normal(1 << 16) + 1j * rng.standard_normal(1 << 16))).astype(np.complex64)
out = {}
for name in ("channel_model", "source_head_sink"):
    tb = gr.top_block()
    src = blocks.vector_source_c(vec.tolist(), True)
    head = blocks.head(gr.sizeof_gr_complex, n)
    sink = blocks.null_sink(gr.sizeof_gr_complex)
    if name == "channel_model":
        cm = channels.channel_model(noise_voltage=0.01, frequency_offset=1e-3, epsilon=1.0 + 0.5e-6,
                                    taps=[1.0 + 0j], noise_seed=7)
        tb.connect(src, head, cm, sink)
    else:
        tb.connect(src, head, sink)
    w0, c0 = time.perf_counter(), time.process_time()
    tb.run()
    out[name] = {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0}
print(json.dumps(out))
"""


def every_effect_profile():
    """The testbed profile with the impairments the fit cannot identify switched on."""
    return load_profile("testbed").replace(impairments={"cfo_hz": 1500.0, "clock_ppm": 20.0, "clip_level": 0.9})


def gnuradio_channel_model(n: int = GR_SAMPLES) -> dict:
    """GNU Radio's channel_model on ``n`` samples: MS/s per CPU-second and per wall second."""
    from tests.peers import run_gr

    res = json.loads(run_gr(GR_SCRIPT, str(n), timeout=300.0).stdout.strip().splitlines()[-1])
    cm = res["channel_model"]
    return {"samples": n, "cpu_msps": n / cm["cpu_s"] / 1e6, "wall_msps": n / cm["wall_s"] / 1e6,
            "flowgraph_overhead_cpu_share": res["source_head_sink"]["cpu_s"] / cm["cpu_s"]}


def link_rate(block: int, total: int = 1 << 23, geometry_step_s: float = 0.0, use_kernels: bool = True) -> dict:
    """``Link.apply_iq`` (gain grid + kernel) on a moving, turning UAV: MS/s per CPU-second and wall.

    ``use_kernels=False`` generates the gain grid by the plain-numpy path (the baseline)."""
    rng = np.random.default_rng(2)
    link = Link(every_effect_profile(), Pose(0.0, 0.0, 0.0, 1.5), rng, geometry_step_s=geometry_step_s)
    link.use_kernels = use_kernels
    x = (0.3 * (rng.standard_normal(block) + 1j * rng.standard_normal(block))).astype(np.complex64)
    dt = block / 2e6
    state = {"t": 0.0}

    def pose(t):
        return Pose(t, 60.0 + 8.0 * t, 40.0 + 2.0 * t, 30.0, 2.0, -3.0, (45.0 + 10.0 * t) % 360.0, 8.0, 2.0, 0.0)

    def run():
        t = state["t"]
        link.apply_iq(x, pose(t), pose(t + dt))
        state["t"] = t + dt

    run()  # compile outside the timing
    reps = max(4, total // block)
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(reps):
        run()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return {"block": block, "samples": reps * block, "cpu_msps": reps * block / cpu / 1e6,
            "wall_msps": reps * block / wall / 1e6}


def kernel_rate(n: int = N, rounds: int = 8) -> dict:
    """The numba kernel alone, every effect on: MS/s per CPU-second."""
    rng = np.random.default_rng(1)
    x, gre, gim = _case(rng)
    out = np.empty_like(x)
    state = np.array([0.2, 0.0])
    ring = np.zeros(CLOCK_RING, np.complex64)  # a link with a sample-clock offset (1 ppm here) keeps this ring
    K.apply_channel_kernel(x, out, state, ring, gre, gim, 256, 1e-6, 1e-3, SIGMA, np.uint64(7), np.uint64(0), 0.05)
    c0 = time.process_time()
    for r in range(rounds):
        K.apply_channel_kernel(x, out, state, ring, gre, gim, 256, 1e-6, 1e-3, SIGMA, np.uint64(7), np.uint64(r * N),
                               0.05)
    return {"cpu_msps": rounds * N / (time.process_time() - c0) / 1e6}


def throughput_table() -> dict:
    """Every figure of this file in one run (ours first, GNU Radio, then ours again: the ratio
    uses the mean of our two runs, so a load change during the run shows as their spread).
    ``exact``: the geometry at every block (the default); ``grid``: every 0.1 s of pose time;
    ``exact-numpy``: the default with the gain grid generated by the plain-numpy path (the
    speed-up's baseline)."""
    from channel.link import GEOMETRY_STEP_S

    cases = [(mode, b) for mode in ("exact", "grid") for b in (EMULATOR_BLOCK, 65536, 262144)]
    cases += [("exact-numpy", b) for b in (16384, 65536)]
    step = {"exact": 0.0, "grid": GEOMETRY_STEP_S, "exact-numpy": 0.0}

    def rate(c):
        return link_rate(c[1], geometry_step_s=step[c[0]], use_kernels=c[0] != "exact-numpy")

    ours = {c: [rate(c)] for c in cases}
    kern = [kernel_rate()]
    gr = gnuradio_channel_model()
    for c in cases:
        ours[c].append(rate(c))
    kern.append(kernel_rate())
    out = {"gnuradio_channel_model": gr, "kernel_cpu_msps": [k["cpu_msps"] for k in kern], "link": {}}
    for (mode, b), runs in ours.items():
        cpu = [r["cpu_msps"] for r in runs]
        out["link"][f"{mode}/{b}"] = {"cpu_msps": cpu, "wall_msps": [r["wall_msps"] for r in runs],
                                      "ratio_vs_gnuradio_cpu": float(np.mean(cpu)) / gr["cpu_msps"]}
    out["kernel_ratio_vs_gnuradio_cpu"] = float(np.mean(out["kernel_cpu_msps"])) / gr["cpu_msps"]
    return out


def test_bench_link_against_gnuradio_channel_model():
    """Per CPU-second, ``Link.apply_iq`` with every effect on against GNU Radio's channel_model
    with four effects, measured in the same run. Asserts only that we are faster (ratio > 1);
    the figures are printed and recorded for the README."""
    from tests.peers import need_gnuradio

    need_gnuradio()
    table = throughput_table()
    print(json.dumps(table, indent=2))
    assert table["kernel_ratio_vs_gnuradio_cpu"] > 1.0
    assert table["link"]["exact/65536"]["ratio_vs_gnuradio_cpu"] > 1.0
    assert table["link"][f"exact/{EMULATOR_BLOCK}"]["ratio_vs_gnuradio_cpu"] > 1.0


if __name__ == "__main__":
    print(json.dumps(throughput_table(), indent=2))
