"""``RXStreamer``: a forward time jump (the transmitter was silent) is heard as the noise floor,
made as it is read.

Before, the whole silence (up to 2**26 samples) was made the moment the frame after it
arrived: a 30 s jump at 2 MS/s put 480 MB of noise in memory at once.
"""

from __future__ import annotations

import tracemalloc

import numpy as np

from vusrp import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode
from vusrp.frontend import RxFrontEnd
from vusrp.rx import RXStreamer
from vusrp.wire import Flag, Format, FrameHeader, Kind

from tests.frame_sources import ListSource

__all__: list[str] = []

RATE_HZ = 2e6
NOISE_DBFS = -40.0
TIMEOUT_S = 0.05


def _frames(jump: int, n: int = 1000) -> list[tuple[FrameHeader, np.ndarray]]:
    """A burst of *n* samples at tick 0, silence, another of *n* at tick n + jump, and a third."""
    out = []
    for seq, tick in enumerate((0, n + jump, 2 * n + jump)):
        x = np.full(n, 0.5 + 0.25j * seq, np.complex64)
        header = FrameHeader(Kind.DATA, Format.FC32, Flag.EOB if seq == 2 else Flag(0), 0, n, seq, tick, 0,
                             RATE_HZ, 0.0)
        out.append((header, x))
    return out


def _streamer(frames, cpu_format: str = "fc32") -> RXStreamer:
    frontend = RxFrontEnd(np.random.default_rng(7), rate_hz=RATE_HZ, noise_dbfs=NOISE_DBFS)
    streamer = RXStreamer(ListSource(frames), StreamArgs(cpu_format), frontend)
    streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    return streamer


def _read_all(streamer: RXStreamer, size: int) -> tuple[np.ndarray, list[int]]:
    """Every sample up to the end of burst, and the tick of each recv's first sample."""
    buf = np.zeros(size, np.complex64)
    md = RXMetadata()
    parts, ticks = [], []
    while True:
        n = streamer.recv(buf, md, TIMEOUT_S)
        assert md.error_code == RXMetadataErrorCode.none, md.strerror()
        parts.append(buf[:n].copy())
        ticks.append(md.time_spec.to_ticks(RATE_HZ))
        if md.end_of_burst:
            return np.concatenate(parts), ticks


def test_a_long_silence_is_made_as_it_is_read_not_all_at_once():
    jump = 1 << 22  # 32 MiB of complex64 if made at once
    streamer = _streamer(_frames(jump))
    buf = np.zeros(1000, np.complex64)
    md = RXMetadata()
    assert streamer.recv(buf, md, TIMEOUT_S) == 1000  # the first burst
    tracemalloc.start()
    try:
        n = streamer.recv(buf, md, TIMEOUT_S)  # reads the next frame, finds the jump, returns noise
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert n == 1000 and md.time_spec.to_ticks(RATE_HZ) == 1000
    # the noise floor at -40 dBFS (tolerance: 1000 samples, a chi-square of 2000 degrees: +-0.5 dB is 8 sigma)
    assert abs(10 * np.log10(np.mean(np.abs(buf) ** 2)) - NOISE_DBFS) < 0.5
    assert peak < 4 << 20, f"{peak / 2**20:.1f} MiB held for a {jump}-sample silence"


def test_the_silence_and_what_follows_it_are_the_same_however_they_are_read():
    jump = 200_000  # more than three _SILENCE_CHUNKs, not a multiple of one
    reads = {size: _read_all(_streamer(_frames(jump)), size) for size in (997, 65_536, 300_000)}
    one_shot, _ = reads[300_000]
    assert one_shot.shape == (3000 + jump,)
    for size, (samples, ticks) in reads.items():
        np.testing.assert_array_equal(samples, one_shot, err_msg=f"read {size} at a time")
        assert ticks[0] == 0 and all(b > a for a, b in zip(ticks, ticks[1:]))
    # the bursts around it, with the noise floor on them (sigma 0.007 per component: 0.1 is 14 sigma)
    assert np.all(np.abs(one_shot[:1000] - 0.5) < 0.1)
    assert np.all(np.abs(one_shot[1000 + jump:2000 + jump] - (0.5 + 0.25j)) < 0.1)
    assert np.all(np.abs(one_shot[2000 + jump:] - (0.5 + 0.5j)) < 0.1)
    silence = one_shot[1000:1000 + jump]
    assert abs(10 * np.log10(np.mean(np.abs(silence) ** 2)) - NOISE_DBFS) < 0.1  # 4e5 degrees: 0.1 dB is 30 sigma


def test_a_silence_is_seeded_so_a_seed_gives_the_same_stream():
    a, _ = _read_all(_streamer(_frames(100_000)), 4096)
    b, _ = _read_all(_streamer(_frames(100_000)), 4096)
    np.testing.assert_array_equal(a, b)


def test_sc16_silence_is_quantised_like_the_frames():
    samples = []
    streamer = _streamer(_frames(70_000), "sc16")
    buf = np.zeros((50_000, 2), np.int16)
    md = RXMetadata()
    while True:
        n = streamer.recv(buf, md, TIMEOUT_S)
        samples.append(buf[:n].copy())
        if md.end_of_burst:
            break
    y = np.concatenate(samples)
    assert y.shape == (72_000 + 1000, 2)
    assert np.all(y % 16 == 0)  # 12-bit ADC samples in the int16 MSBs, the silence included
