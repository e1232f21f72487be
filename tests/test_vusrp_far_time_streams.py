"""Streams at large device times (a clock set with ``set_time_now`` to UNIX or GPS time): the
lockstep clock stays on the sample tick, untimed bursts go out at the set time, realtime pacing
follows the set clock, resampled streams are stamped from the exact rates and rate changes keep
the stream time exact. Each case failed before (the figures in the docstrings)."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

import vusrp
from vusrp import RXMetadata, StreamArgs, StreamCMD, StreamMode, TimeSpec, TXMetadata

UNIX_S = 1_700_000_000


def _pair(port: int, rx_args: str, tx_args: str):
    addr = f"tcp://127.0.0.1:{port}"
    rx = vusrp.open(f"type=zmq,addr={addr},noise_dbfs=off,{rx_args}")
    tx = vusrp.open(f"type=zmq,addr={addr},{tx_args}")
    return rx, tx


@contextlib.contextmanager
def _realtime_tx(port: int):
    """A realtime 1 MS/s TX device (1000 samples per frame) and its stream, with an RX streaming."""
    rx, tx = _pair(port, "rate=1e6,clock=realtime", "rate=1e6,clock=realtime,spp=1000")
    try:
        ts = tx.get_tx_stream(StreamArgs("fc32"))
        rx.get_rx_stream(StreamArgs("fc32")).issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        yield tx, ts
    finally:
        rx.close()
        tx.close()


@pytest.mark.parametrize("rate_hz", [30_720_000, 61_440_000])
def test_lockstep_clock_is_the_next_samples_tick_at_unix_time(free_port, rate_hz):
    """get_time_now() after a recv is the next sample's tick exactly (it was 5 ticks early at
    30.72 MS/s: the clock was one float), so a timed command there starts on that sample."""
    rx, tx = _pair(free_port, f"rate={rate_hz}", f"rate={rate_hz}")
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=1000))
        t0 = TimeSpec(UNIX_S, 777 / rate_hz)
        ts.send(np.full(1000, 0.5, np.complex64), TXMetadata(has_time_spec=True, time_spec=t0, start_of_burst=True),
                5.0)
        md, buf = RXMetadata(), np.zeros(4000, np.complex64)
        assert rs.recv(buf, md, 5.0) == 1000
        now = rx.get_time_now()
        assert now.to_ticks(rate_hz) == t0.to_ticks(rate_hz) + 1000
        rs.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=1000, stream_now=False, time_spec=now))
        # sample k of the stream is k / 2^16 (exact in float32, inside the RX's full scale)
        ts.send((np.arange(1000, 4000) * 2.0**-16).astype(np.complex64), TXMetadata(end_of_burst=True), 5.0)
        n = rs.recv(buf, md, 5.0)
        assert n == 1000 and md.error_code == vusrp.RXMetadataErrorCode.none
        assert buf[0] == 1000 * 2.0**-16 and md.time_spec.to_ticks(rate_hz) == t0.to_ticks(rate_hz) + 1000
    finally:
        rx.close()
        tx.close()


def test_an_untimed_burst_after_set_time_now_goes_out_at_the_set_time(free_port):
    """UHD sends an untimed burst "now": after set_time_now(1.7e9) the RX saw it at 0 s, and a
    timed RX command at the RX clock then never started."""
    rx, tx = _pair(free_port, "rate=2e6", "rate=2e6")
    try:
        rx.set_time_now(TimeSpec(UNIX_S))
        tx.set_time_now(TimeSpec(UNIX_S))
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        ts.send(np.full(1000, 0.5, np.complex64), TXMetadata(start_of_burst=True), 5.0)
        ts.send(np.full(1000, 0.5, np.complex64), TXMetadata(end_of_burst=True), 5.0)  # continues the burst
        md, buf = RXMetadata(), np.zeros(2000, np.complex64)
        got = rs.recv(buf, md, 5.0)
        assert md.time_spec.to_ticks(2e6) == UNIX_S * 2_000_000
        while got < 2000:
            n = rs.recv(buf[got:], md, 5.0)
            assert n and md.time_spec.to_ticks(2e6) == UNIX_S * 2_000_000 + got
            got += n
        rs.issue_stream_cmd(StreamCMD(StreamMode.stop_cont))
        rs.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=1000, stream_now=False,
                                      time_spec=rx.get_time_now() + TimeSpec(0.01)))
        ts.send(np.full(100_000, 0.5, np.complex64), TXMetadata(start_of_burst=True, end_of_burst=True), 5.0)
        assert rs.recv(buf, md, 5.0) == 1000 and md.error_code == vusrp.RXMetadataErrorCode.none
    finally:
        rx.close()
        tx.close()


@pytest.mark.timeout(60)  # it returns: the send slept for decades before
def test_realtime_pacing_follows_set_time_now(free_port):
    """A burst timed 100 ms after the set clock is sent about 100 ms later (the pacer counted
    from the first frame's tick near 0 and slept for decades)."""
    rx, tx = _pair(free_port, "rate=2e6,clock=realtime", "rate=2e6,clock=realtime")
    try:
        tx.set_time_now(TimeSpec(UNIX_S))
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        ts.send(np.full(2000, 0.5, np.complex64), TXMetadata(start_of_burst=True, end_of_burst=True), 1.0)
        when = tx.get_time_now() + TimeSpec(0.1)
        sent = ts.send(np.full(2000, 0.5, np.complex64),
                       TXMetadata(has_time_spec=True, time_spec=when, start_of_burst=True, end_of_burst=True), 1.0)
        assert sent == 2000
    finally:
        rx.close()
        tx.close()


@pytest.mark.parametrize("start_s", [100, UNIX_S])
def test_an_approximated_resampling_is_stamped_from_the_exact_rates(free_port, start_s):
    """61.44 -> 1 MS/s resamples as 16/983; the first sample's time came from the tick count
    scaled by 16/983 (+69,176 s at 1.7e9 s, +4 ms at 100 s). Now within one RX sample."""
    rx, tx = _pair(free_port, "rate=1e6", "rate=61.44e6")
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        ts.send(np.full(61440, 0.5, np.complex64),
                TXMetadata(has_time_spec=True, time_spec=TimeSpec(start_s), start_of_burst=True, end_of_burst=True), 5.0)
        md, buf = RXMetadata(), np.zeros(2000, np.complex64)
        assert rs.recv(buf, md, 5.0) > 0
        assert abs(md.time_spec.to_ticks(1e6) - start_s * 1_000_000) <= 1
    finally:
        rx.close()
        tx.close()


@pytest.mark.parametrize("old_hz,new_hz", [(61.44e6, 30.72e6), (2e6, 61.44e6), (61.44e6, 2e6)])
def test_set_tx_rate_at_unix_time_keeps_the_stream_time_exact(free_port, old_hz, new_hz):
    """The sink's tick count is rescaled exactly (in floats at ~1e17 ticks it moved by 1-6
    samples)."""
    rx, tx = _pair(free_port, f"rate={old_hz}", f"rate={old_hz}")
    try:
        ts = tx.get_tx_stream(StreamArgs("fc32"))
        rx.get_rx_stream(StreamArgs("fc32")).issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        t0 = TimeSpec(UNIX_S, 12345 / old_hz)
        ts.send(np.ones(1000, np.complex64), TXMetadata(has_time_spec=True, time_spec=t0, start_of_burst=True), 5.0)
        end_ticks = t0.to_ticks(old_hz) + 1000
        tx.set_tx_rate(new_hz)
        ts.send(np.ones(10, np.complex64), TXMetadata(), 5.0)
        sink = ts.sink
        assert sink.rate_hz == new_hz
        want = end_ticks * int(new_hz) / int(old_hz)  # exact ratio of integers
        assert abs(sink.next_ticks - 10 - want) <= 0.5
    finally:
        rx.close()
        tx.close()


def test_set_time_now_mid_burst_takes_effect_at_the_next_burst(free_port):
    """Realtime, a set_time_now inside a burst: the burst goes on paced (every frame had been
    counted late, sent unpaced) and the next untimed burst goes out at the device time."""
    with _realtime_tx(free_port) as (tx, ts):
        x = np.zeros(1000, np.complex64)
        ts.send(x, TXMetadata(start_of_burst=True))
        tx.set_time_now(TimeSpec(1000.0))
        for _ in range(100):
            ts.send(x, TXMetadata())
        ts.send(x, TXMetadata(end_of_burst=True))
        assert ts.sink.stats.late_frames == 0 and ts.sink.next_ticks == 102_000
        ts.send(x, TXMetadata(start_of_burst=True, end_of_burst=True))
        start_s = (ts.sink.next_ticks - 1000) / 1e6
        assert 1000.0 <= start_s <= tx.get_time_now().get_real_secs()


def test_set_time_now_backwards_does_not_stall_a_realtime_sender(free_port):
    """A stream cannot go back in time: after set_time_now(0) following a burst at 3 s, an untimed
    burst goes out at once at the stream's own time (it had waited for the 3 s jump back)."""
    with _realtime_tx(free_port) as (tx, ts):
        x = np.zeros(1000, np.complex64)
        tx.set_time_now(TimeSpec(3.0))
        ts.send(x, TXMetadata(start_of_burst=True, end_of_burst=True))
        end = ts.sink.next_ticks
        tx.set_time_now(TimeSpec(0.0))
        before = ts.sink.stats.late_frames
        ts.send(x, TXMetadata(start_of_burst=True, end_of_burst=True))
        assert ts.sink.next_ticks == end + 1000 and ts.sink.stats.late_frames == before
        assert ts.sink._pace_origin[1] == end  # due now: not 3 s of samples in the future


@pytest.mark.timeout(60)  # it returns: the send slept for decades before
def test_a_timed_send_in_an_open_burst_after_set_time_now_is_paced_from_the_set_clock(free_port):
    """A continuous stream (no EOB), set_time_now(UNIX time), then a frame timed 0.1 s ahead: it
    goes out (the pacing stayed at tick 0 and the send slept for decades)."""
    with _realtime_tx(free_port) as (tx, ts):
        x = np.zeros(1000, np.complex64)
        ts.send(x, TXMetadata(start_of_burst=True))
        ts.send(x, TXMetadata())
        tx.set_time_now(TimeSpec(UNIX_S))
        assert ts.send(x, TXMetadata(has_time_spec=True, time_spec=TimeSpec(UNIX_S, 0.1))) == 1000
        assert ts.sink.next_ticks == UNIX_S * 1_000_000 + 101_000


def test_a_timed_burst_after_set_time_now_backwards_is_paced_in_device_time(free_port):
    """After a burst at 3 s and set_time_now(0), a burst timed at 0.2 s is due 0.2 s after the
    set, not 2.8 s in the past (every frame had gone out at once, counted late)."""
    with _realtime_tx(free_port) as (tx, ts):
        x = np.zeros(1000, np.complex64)
        tx.set_time_now(TimeSpec(3.0))
        ts.send(x, TXMetadata(start_of_burst=True, end_of_burst=True))
        tx.set_time_now(TimeSpec(0.0))
        ts.send(np.zeros(100_000, np.complex64), TXMetadata(has_time_spec=True, time_spec=TimeSpec(0.2),
                                                            start_of_burst=True, end_of_burst=True))
        assert ts.sink._pace_origin[1] <= 200_000  # anchored in device time, not at the stream's 3 s
        assert ts.sink.stats.late_frames == 0

