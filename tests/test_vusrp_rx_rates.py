"""``RXStreamer`` across sample-rate changes: resampler reuse, losses while resampling, ``set_rx_rate``.

Most tests feed hand-made frames from an in-memory frame source (exact control over ticks,
rates and flags); one goes through ``VirtualUSRP`` over ``inproc://``.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

import vusrp
from vusrp import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TXMetadata
from vusrp.frontend import RxFrontEnd
from vusrp.resample import StreamingResampler
from vusrp.rx import RXStreamer
from vusrp.wire import Flag, Format, FrameHeader, Kind

from tests.frame_sources import ListSource

__all__: list[str] = []

TIMEOUT_S = 0.05  # every recv times out quickly once the in-memory source is empty


def _frame(seq: int, tick: int, rate_hz: float, x: np.ndarray, flags: int = 0,
           lost: int = 0) -> tuple[FrameHeader, np.ndarray]:
    header = FrameHeader(Kind.DATA, Format.FC32, Flag(flags), 0, x.size, seq, tick, lost, rate_hz, 0.0)
    return header, np.asarray(x, np.complex64)


def _streamer(frames: list[tuple[FrameHeader, np.ndarray]], rate_hz: float) -> tuple[RXStreamer, RxFrontEnd]:
    """A started streamer (no noise, so silence would show as exact zeros) and its front end."""
    frontend = RxFrontEnd(np.random.default_rng(1), rate_hz=rate_hz, noise_dbfs=None)
    streamer = RXStreamer(ListSource(frames), StreamArgs("fc32"), frontend)
    streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    return streamer, frontend


def _recv_until_timeout(streamer: RXStreamer, size: int,
                        max_calls: int = 1000) -> list[tuple[int, float, RXMetadataErrorCode, int, np.ndarray]]:
    """(n, time_spec seconds, error code, lost samples, samples) of each recv up to the first timeout."""
    buf = np.zeros(size, np.complex64)
    md = RXMetadata()
    out = []
    for _ in range(max_calls):
        n = streamer.recv(buf, md, TIMEOUT_S)
        if md.error_code == RXMetadataErrorCode.timeout:
            return out
        out.append((n, md.time_spec.get_real_secs(), md.error_code, md.lost_samples, buf[:n].copy()))
    raise AssertionError("the stream never timed out")


def _assert_contiguous(results, rate_hz: float) -> None:
    """Each buffer starts where the previous one ended (to within one sample at *rate_hz*)."""
    for (n0, t0, *_), (_, t1, *_) in zip(results, results[1:]):
        assert abs((t1 - t0) * rate_hz - n0) <= 1, (t0, n0, t1)


def test_resampling_resumes_after_frames_at_the_rx_rate():
    """2 MS/s, then 1 MS/s, then 2 MS/s frames into a 1 MS/s RX: one seamless timeline."""
    rng = np.random.default_rng(11)
    levels = rng.uniform(0.2, 0.8, 3)
    frames = [_frame(0, 0, 2e6, np.full(4000, levels[0])),        # 0 .. 2 ms
              _frame(1, 2000, 1e6, np.full(4000, levels[1])),     # 2 .. 6 ms
              _frame(2, 12000, 2e6, np.full(4000, levels[2]))]    # 6 .. 8 ms
    streamer, _ = _streamer(frames, 1e6)
    results = _recv_until_timeout(streamer, 1000)
    assert all(code == RXMetadataErrorCode.none for _, _, code, _, _ in results)
    _assert_contiguous(results, 1e6)
    assert results[0][1] == 0.0
    y = np.concatenate([r[4] for r in results])
    assert abs(y.size - 8000) <= 20  # the last filter tail may still be in flight (no EOB)
    assert not np.any(y == 0)  # no silence invented at the rate switches
    # away from the switches (filter edges) each level sits at its own time
    np.testing.assert_allclose(y[200:1800].real, levels[0], atol=0.01)
    np.testing.assert_allclose(y[2200:5800].real, levels[1], atol=0.01)
    np.testing.assert_allclose(y[6200:7800].real, levels[2], atol=0.01)


def test_loss_while_resampling_is_counted_and_timed_at_the_rx_rate():
    """2 MS/s TX, 1 MS/s RX, 4000 source samples (2 ms) lost: 2000 RX samples lost, the rest on time."""
    rng = np.random.default_rng(12)
    before = (0.5 + 0.01 * rng.standard_normal(4000)).astype(np.complex64)
    after = (-0.5 + 0.01 * rng.standard_normal(8000)).astype(np.complex64)
    frames = [_frame(0, 0, 2e6, before),                                   # 0 .. 2 ms
              _frame(1, 8000, 2e6, after[:4000], Flag.GAP, lost=4000),     # 2 .. 4 ms lost
              _frame(2, 12000, 2e6, after[4000:], Flag.EOB)]
    streamer, _ = _streamer(frames, 1e6)
    results = _recv_until_timeout(streamer, 1500)
    overflows = [i for i, r in enumerate(results) if r[2] == RXMetadataErrorCode.overflow]
    assert len(overflows) == 1
    i = overflows[0]
    _, t_overflow, _, lost, _ = results[i]
    good_before = sum(r[0] for r in results[:i])
    assert abs(lost - 2000) <= 1  # RX-rate samples, not the source's 4000
    assert good_before + lost == 4000  # what came and what was lost fill the 4 ms exactly
    assert abs(t_overflow * 1e6 - 4000) <= 1  # the time of the next good sample
    assert abs(results[i + 1][1] * 1e6 - 4000) <= 1
    _assert_contiguous(results[:i], 1e6)
    _assert_contiguous(results[i + 1:], 1e6)
    # the filter restarts at the gap: what follows is the resampled post-gap signal alone
    y_after = np.concatenate([r[4] for r in results[i + 1:]])
    reference = StreamingResampler(1, 2).process(after)
    assert y_after.size == 4000  # EOB flushes the filter's tail
    np.testing.assert_allclose(y_after[:reference.size], reference, atol=1e-6)
    assert np.all(y_after[:20].real < 0.1)  # no pre-gap +0.5 smeared into the first samples


def test_rx_rate_change_mid_stream_invents_no_samples():
    """0.1 s at 1 MS/s, then set the RX to 2 MS/s: the next 0.1 s arrives as 200,000 samples on time."""
    n = 100_000
    rng = np.random.default_rng(13)
    x = (0.5 + 0.01 * rng.standard_normal(2 * n)).astype(np.complex64)
    frames = [_frame(0, 0, 1e6, x[:n]), _frame(1, n, 1e6, x[n:], Flag.EOB)]
    streamer, frontend = _streamer(frames, 1e6)
    buf = np.zeros(n, np.complex64)
    md = RXMetadata()
    assert streamer.recv(buf, md, TIMEOUT_S) == n
    frontend.rate_hz = 2e6  # what VirtualUSRP.set_rx_rate does
    results = _recv_until_timeout(streamer, 30_000)
    assert all(code == RXMetadataErrorCode.none for _, _, code, _, _ in results)
    assert results[0][1] == pytest.approx(0.1, abs=0.5 / 2e6)
    _assert_contiguous(results, 2e6)
    y = np.concatenate([r[4] for r in results])
    assert y.size == 2 * n
    assert not np.any(y == 0)  # no noise floor (exact zeros here) inserted
    np.testing.assert_allclose(y[100:-100].real, 0.5, atol=0.05)


def test_samples_queued_at_the_old_rate_keep_their_time():
    """Samples already received at 1 MS/s are delivered (with their times), never mixed with 2 MS/s ones."""
    rng = np.random.default_rng(14)
    x = (0.5 + 0.01 * rng.standard_normal(200_000)).astype(np.complex64)
    frames = [_frame(0, 0, 1e6, x[:150_000]), _frame(1, 150_000, 1e6, x[150_000:], Flag.EOB)]
    streamer, frontend = _streamer(frames, 1e6)
    buf = np.zeros(100_000, np.complex64)
    md = RXMetadata()
    assert streamer.recv(buf, md, TIMEOUT_S) == 100_000
    frontend.rate_hz = 2e6
    assert streamer.recv(buf, md, TIMEOUT_S) == 50_000  # the rest of the 1 MS/s frame, alone
    assert md.time_spec.get_real_secs() == pytest.approx(0.1, abs=1e-9)
    np.testing.assert_array_equal(buf[:50_000], x[100_000:150_000])
    results = _recv_until_timeout(streamer, 40_000)
    assert results[0][1] == pytest.approx(0.15, abs=0.5 / 2e6)
    _assert_contiguous(results, 2e6)
    assert sum(r[0] for r in results) == 100_000  # 50 ms at 2 MS/s


def test_timed_start_survives_a_rate_change_before_it():
    """A stream command for t = 50 ms issued at 1 MS/s still starts at 50 ms after a switch to 2 MS/s."""
    x = np.full(200_000, 0.25, np.complex64)
    streamer, frontend = _streamer([_frame(0, 0, 2e6, x, Flag.EOB)], 1e6)
    streamer.issue_stream_cmd(StreamCMD(StreamMode.stop_cont))
    cmd = StreamCMD(StreamMode.start_cont)
    cmd.stream_now = False
    cmd.time_spec = TimeSpec(0.05)
    streamer.issue_stream_cmd(cmd)
    frontend.rate_hz = 2e6
    results = _recv_until_timeout(streamer, 50_000)
    assert results[0][2] == RXMetadataErrorCode.none
    assert results[0][1] == pytest.approx(0.05, abs=1e-9)
    assert sum(r[0] for r in results) == 100_000  # 50 .. 100 ms at 2 MS/s


def test_device_set_rx_rate_while_streaming(free_port):
    """Through ``VirtualUSRP`` (inproc): 0.1 s at 1 MS/s, ``set_rx_rate(2e6)``, then 0.1 s at 2 MS/s."""
    addr = f"inproc://rxrates{free_port}"
    rx = vusrp.open(f"type=zmq,addr={addr},rate=1e6,noise_dbfs=off")
    tx = vusrp.open(f"type=zmq,addr={addr},rate=1e6,spp=10000")
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        x = np.full(200_000, 0.5, np.complex64)
        sent: list[int] = []

        def send() -> None:
            md = TXMetadata()
            md.start_of_burst = md.end_of_burst = True
            sent.append(ts.send(x, md, 10.0))

        thread = threading.Thread(target=send, daemon=True)
        thread.start()
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        buf = np.zeros(100_000, np.complex64)
        md = RXMetadata()
        got = 0
        while got < 100_000:
            n = rs.recv(buf[got:], md, 5.0)
            assert n and md.error_code == RXMetadataErrorCode.none
            got += n
        rx.set_rx_rate(2e6)
        out, times = [], []
        while True:
            n = rs.recv(buf, md, 5.0)
            assert md.error_code == RXMetadataErrorCode.none, md.to_pp_string()
            out.append(buf[:n].copy())
            times.append(md.time_spec.get_real_secs())
            if md.end_of_burst:
                break
        thread.join(10)
        assert sent == [x.size]
        assert times[0] == pytest.approx(0.1, abs=0.5 / 2e6)
        y = np.concatenate(out)
        assert y.size == 200_000
        assert not np.any(y == 0)
        assert rx.get_time_now().get_real_secs() == pytest.approx(0.2, abs=1e-6)
    finally:
        rx.close()
        tx.close()
