"""Throughput of the channel emulator process per link, with every IQ effect on (pytest-benchmark).

Run: ``python -m pytest -q bench/test_bench_emulator.py`` (``-s`` prints the table), or
``python bench/test_bench_emulator.py`` for the table alone. Profile: ``testbed`` (free space,
excess loss, measured antenna patterns with attitude, airframe, two-ray ground, shadowing,
Rician fading with Doppler, dropouts, thermal noise) plus a carrier offset, a 20 ppm sample
clock offset and front-end clipping. Three measurements, all in one process on one core:

* ``step``: ``Emulator.step`` (every link's ``apply_iq`` and the sum per receiver) on N x M
  links, output sockets replaced by a counter: the channel work per link.
* ``split``: where the time of one link goes: the gain grid (``Link.iq_gains``, numpy) against
  the rest of ``apply_iq`` (the numba kernel).
* ``sockets``: one link end to end through real loopback ZeroMQ sockets (vusrp sender ->
  emulator -> vusrp receiver, lockstep credit), the transport included.

The target is >= 100 MS/s per link. The ratio to a plain numpy complex multiply of the same
block (measured in the same run) is reported as the machine-independent figure. What each test
asserts, every figure measured in the same run:

* ``step``: the emulator adds little to its links' channel work: ``Emulator.step`` per link costs at
  most ``STEP_OVER_APPLY_MAX`` times one ``Link.apply_iq`` of the same block (the per-link target is
  then a property of ``apply_iq``, which ``bench/test_bench_channel.py`` checks against its baselines);
* ``split``: the gain grid costs at most ``GRID_SHARE_MAX`` of a link's time (the plain-numpy grid,
  ``use_kernels = False``, took 0.74 of it in a check run, the numba grid 0.16); a grid that cost more
  than ``apply_iq`` itself would read as a share near 1, so the split is also checked to be one;
* ``sockets``: lossless (every sample arrives, nothing dropped or malformed) and the channel work is
  at least ``BUSY_SHARE_MIN`` of the wall time end to end (sender, emulator and receiver share this one
  process: 0.30 in a check run at load 3.7).
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from channel import Pose, load_profile
from channel.emulator import Emulator, EmulatorConfig, RxSpec, TxSpec

__all__: list[str] = []

BLOCK = 65536
STEP_OVER_APPLY_MAX = 1.5  # Emulator.step per link / Link.apply_iq of one block (check run: 1.07)
GRID_SHARE_MAX = 0.5  # gain grid / (grid + kernel) of one link (check run: numba 0.16, numpy path 0.74)
BUSY_SHARE_MIN = 0.1  # channel work / wall time end to end over loopback tcp (check run: 0.30)


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def every_effect_profile():
    return load_profile("testbed").replace(impairments={"cfo_hz": 1500.0, "clock_ppm": 20.0, "clip_level": 0.9})


def _config(n_tx: int, n_rx: int, block: int = BLOCK) -> EmulatorConfig:
    txs = [TxSpec(f"r{i}", f"tcp://127.0.0.1:{_port()}", Pose(0.0, 60.0 * i, 20.0, 1.5)) for i in range(n_tx)]
    rxs = [RxSpec(f"u{j}", f"tcp://127.0.0.1:{_port()}", Pose(0.0, 100.0, 50.0 * j, 40.0, 2.0, -3.0, 45.0, 8.0))
           for j in range(n_rx)]
    return EmulatorConfig(profile=every_effect_profile(), txs=txs, rxs=rxs, block=block, seed=3)


def _offline(emu: Emulator, x: np.ndarray) -> None:
    """Feed every input *x*, count outputs (no sockets in the timed path)."""
    for inp in emu.inputs:
        inp.take = lambda t0, n, _x=x: _x[:n]
    for out in emu.outputs:
        out.send = lambda y, t0, f, eob=False: None
    emu.tick = 0


def _numpy_baseline_s(x: np.ndarray) -> float:
    g = np.complex64(0.5 + 0.1j)
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        _ = x * g
        best = min(best, time.perf_counter() - t0)
    return best


def measure_step(n_tx: int, n_rx: int, rounds: int = 20) -> dict:
    """Channel work per link in ``Emulator.step``; returns MS/s per link, the numpy ratio and the ratio to
    one ``Link.apply_iq`` of the same block (the first link, the one that carries the noise)."""
    rng = np.random.default_rng(1)
    x = (0.3 * (rng.standard_normal(BLOCK) + 1j * rng.standard_normal(BLOCK))).astype(np.complex64)
    config = _config(n_tx, n_rx)
    emu = Emulator(config)
    try:
        _offline(emu, x)
        emu.step(BLOCK, False)  # compile, warm caches
        best = np.inf
        for _ in range(rounds):
            t0 = time.perf_counter()
            emu.step(BLOCK, False)
            best = min(best, time.perf_counter() - t0)
        link, pose = emu.links[0][0], config.rxs[0].pose
        apply_s = np.inf
        for _ in range(rounds):
            t0 = time.perf_counter()
            link.apply_iq(x, pose, pose)
            apply_s = min(apply_s, time.perf_counter() - t0)
    finally:
        emu.close()
    links = n_tx * n_rx
    per_link_s = best / links
    return {"links": links, "msps_per_link": BLOCK / per_link_s / 1e6,
            "numpy_multiply_ratio": per_link_s / _numpy_baseline_s(x), "apply_iq_us": apply_s * 1e6,
            "step_over_apply_iq": per_link_s / apply_s}


def measure_split(rounds: int = 20) -> dict:
    """Gain grid (numpy) against kernel (numba) for one link and one block."""
    rng = np.random.default_rng(2)
    x = (0.3 * (rng.standard_normal(BLOCK) + 1j * rng.standard_normal(BLOCK))).astype(np.complex64)
    emu = Emulator(_config(1, 1))
    link = emu.links[0][0]
    emu.close()
    a = Pose(0.0, 100.0, 0.0, 40.0, 2.0, -3.0, 45.0, 8.0)
    b = Pose(BLOCK / 2e6, 100.0 + 8.0 * BLOCK / 2e6, 0.0, 40.0, 2.0, -3.0, 45.0, 8.0)
    link.apply_iq(x, a, b)
    grid_s = total_s = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        link.iq_gains(BLOCK, a, b)
        t1 = time.perf_counter()
        link.apply_iq(x, a, b)
        t2 = time.perf_counter()
        grid_s, total_s = min(grid_s, t1 - t0), min(total_s, t2 - t1)
    kernel_s = max(total_s - grid_s, 1e-9)  # apply_iq = the gain grid + the kernel (+ a few checks)
    return {"grid_us": grid_s * 1e6, "kernel_us": kernel_s * 1e6, "apply_iq_us": total_s * 1e6,
            "kernel_msps": BLOCK / kernel_s / 1e6, "grid_share": grid_s / (grid_s + kernel_s)}


def measure_sockets(seconds_of_samples: float = 2.0, block: int = 16384) -> dict:
    """One link end to end over loopback TCP in lockstep (transport included)."""
    from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender

    config = _config(1, 1, block)
    n = int(seconds_of_samples * config.rate_hz)
    x = (0.3 * np.exp(1j * np.linspace(0, 100, n))).astype(np.complex64)
    sender = StreamSender(config.txs[0].addr, EndpointOptions(bind=True), rate_hz=config.rate_hz, spp=block)
    emu = Emulator(config)
    thread = threading.Thread(target=emu.run, daemon=True)
    receiver = StreamReceiver(config.rxs[0].addr, EndpointOptions(bind=False))
    try:
        emu.links[0][0].apply_iq(x[:block], config.rxs[0].pose, config.rxs[0].pose)  # compile first
        thread.start()
        receiver.start()
        feeder = threading.Thread(target=sender.send, args=(x,), kwargs={"sob": True, "eob": True, "timeout_s": 30})
        t0 = time.perf_counter()
        feeder.start()
        got = 0
        while got < n:
            frame = receiver.recv_frame(30.0)
            if frame is None:
                raise RuntimeError(f"emulator stalled after {got} samples")
            got += frame[1].shape[0]
        wall = time.perf_counter() - t0
        feeder.join(10)
        thread.join(10)
        stats = emu.stats()
    finally:
        emu.stopping = True
        receiver.close(0)
        emu.close()
        sender.close(0)
    rx_stats = stats["rx"][config.rxs[0].name]
    tx_stats = stats["tx"][config.txs[0].name]
    return {"msps_end_to_end": n / wall / 1e6, "channel_busy_share": emu.busy_s / wall, "samples": n,
            "received": got, "receiver_lost_samples": receiver.stats.lost_samples,
            "receiver_bad_frames": receiver.stats.bad_frames, "emulator_dropped": rx_stats["dropped_samples"],
            "upstream_lost": tx_stats["lost_samples"], "sender_lost": sender.stats.lost_samples}


@pytest.mark.parametrize("n_tx, n_rx", [(1, 1), (2, 2), (4, 2)])
def test_bench_emulator_step_per_link(benchmark, n_tx, n_rx):
    result = benchmark.pedantic(measure_step, args=(n_tx, n_rx), rounds=1, iterations=1)
    benchmark.extra_info.update(result)
    print(f"\nstep {n_tx}x{n_rx}: {result['msps_per_link']:.1f} MS/s per link, "
          f"{result['numpy_multiply_ratio']:.1f}x a numpy complex multiply, "
          f"{result['step_over_apply_iq']:.2f}x one Link.apply_iq")
    # the >= 100 MS/s per link target rests on apply_iq; the emulator around it adds at most STEP_OVER_APPLY_MAX
    assert result["step_over_apply_iq"] <= STEP_OVER_APPLY_MAX


def test_bench_emulator_time_split(benchmark):
    result = benchmark.pedantic(measure_split, rounds=1, iterations=1)
    benchmark.extra_info.update(result)
    print(f"\nsplit: grid {result['grid_us']:.0f} us, kernel {result['kernel_us']:.0f} us "
          f"({result['kernel_msps']:.0f} MS/s), grid share {100 * result['grid_share']:.0f} %")
    assert result["grid_us"] < result["apply_iq_us"]  # the split is one: apply_iq includes the grid
    assert result["grid_share"] <= GRID_SHARE_MAX  # the gain grid is not the link's bottleneck (module docstring)


def test_bench_emulator_sockets_one_link(benchmark):
    result = benchmark.pedantic(measure_sockets, rounds=1, iterations=1)
    benchmark.extra_info.update(result)
    print(f"\nsockets: {result['msps_end_to_end']:.1f} MS/s end to end, "
          f"channel work {100 * result['channel_busy_share']:.0f} % of the wall time")
    # lossless in lockstep: every sample arrived, none dropped, lost or malformed on the way
    assert result["received"] == result["samples"]
    assert result["receiver_lost_samples"] == result["emulator_dropped"] == result["upstream_lost"] == 0
    assert result["sender_lost"] == result["receiver_bad_frames"] == 0
    # the transport (all three ends in this process) costs at most 1 / BUSY_SHARE_MIN - 1 times the channel work
    assert result["channel_busy_share"] >= BUSY_SHARE_MIN


if __name__ == "__main__":  # pragma: no cover
    for shape in ((1, 1), (2, 2), (4, 2)):
        print("step", shape, measure_step(*shape))
    print("split", measure_split())
    print("sockets", measure_sockets())
