"""UHD ``recv``/``send`` semantics in detail: bursts, sequence errors, bad packets, late commands, async TX."""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np
import pytest
import zmq

import vusrp
from vusrp import (RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TXAsyncMetadata,
                   TXMetadata, TXMetadataEventCode)
from vusrp.wire import Flag, FrameHeader, Kind, decode_frame, encode_frame

RATE = 1e6


class _RawPeer:
    """A bare DEALER speaking the wire format by hand: frames with any seq, time and flags."""

    def __init__(self, addr: str) -> None:
        self.socket = zmq.Context.instance().socket(zmq.DEALER)
        self.socket.linger = 0
        self.socket.rcvtimeo = 5000
        self.socket.bind(addr)
        self.seq = 0

    def wait_for_receiver(self) -> int:
        """The receiver's first credit frame proves it is connected; return the samples granted."""
        header, _ = decode_frame(self.socket.recv_multipart())
        assert header.kind == Kind.CREDIT
        return header.num_samps

    def send(self, samples: np.ndarray, ticks: int, seq: int, flags: int = 0, lost: int = 0) -> None:
        header = FrameHeader(Kind.DATA, 1, flags, 0, samples.size, seq, ticks, lost, RATE, 3.4e9)
        self.socket.send_multipart(encode_frame(header, samples))

    def close(self) -> None:
        self.socket.close()


def _ramp(first: int, n: int) -> np.ndarray:
    return (np.arange(first, first + n, dtype=np.float32) * np.float32(1e-6)).astype(np.complex64)


@pytest.fixture
def rx_from_raw(free_port):
    addr = f"tcp://127.0.0.1:{free_port}"
    peer = _RawPeer(addr)
    rx = vusrp.open(f"type=zmq,addr={addr},rate={RATE},noise_dbfs=off,freq=3.4e9")
    streamer = rx.get_rx_stream(StreamArgs("fc32"))
    streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    streamer.source.start()
    peer.wait_for_receiver()
    yield peer, streamer
    rx.close()
    peer.close()


def test_a_sequence_jump_with_missing_time_is_an_overflow_out_of_sequence(rx_from_raw):
    peer, rs = rx_from_raw
    peer.send(_ramp(0, 100), 0, 0, Flag.SOB)
    peer.send(_ramp(100, 100), 100, 1)
    peer.send(_ramp(300, 100), 300, 3)  # frame 2 (ticks 200..299) lost in transit
    md = RXMetadata()
    buf = np.zeros(1000, np.complex64)
    n = rs.recv(buf, md, 1.0)
    assert n == 200 and md.start_of_burst and md.error_code == RXMetadataErrorCode.none
    assert not md.out_of_sequence and md.time_spec.to_ticks(RATE) == 0
    np.testing.assert_array_equal(buf[:200], _ramp(0, 200))
    n = rs.recv(buf, md, 1.0)
    assert n == 0 and md.error_code == RXMetadataErrorCode.overflow
    assert md.out_of_sequence and md.lost_samples == 100 and md.time_spec.to_ticks(RATE) == 300
    n = rs.recv(buf, md, 0.3)
    assert n == 100 and md.time_spec.to_ticks(RATE) == 300 and md.error_code == RXMetadataErrorCode.none
    np.testing.assert_array_equal(buf[:100], _ramp(300, 100))
    assert rs.lost_samples == 100 and rs.overflows == 1


def test_a_gap_flag_reports_the_exact_loss_without_sequence_error(rx_from_raw):
    peer, rs = rx_from_raw
    peer.send(_ramp(5000, 50), 5000, 7, Flag.GAP, lost=5000)
    md = RXMetadata()
    buf = np.zeros(50, np.complex64)
    assert rs.recv(buf, md, 1.0) == 0
    assert md.error_code == RXMetadataErrorCode.overflow and md.lost_samples == 5000 and not md.out_of_sequence
    assert md.strerror() == "ERROR_CODE_OVERFLOW"
    assert rs.recv(buf, md, 1.0) == 50 and md.time_spec.to_ticks(RATE) == 5000


def test_malformed_frames_surface_once_as_bad_packet_and_the_stream_goes_on(rx_from_raw):
    peer, rs = rx_from_raw
    peer.socket.send_multipart([b"not a frame"])
    peer.socket.send_multipart([b"VUSP" + bytes([1, 0, 9]) + bytes(49), b""])  # unknown format 9
    peer.send(_ramp(0, 100), 0, 0)
    md = RXMetadata()
    buf = np.zeros(100, np.complex64)
    assert rs.recv(buf, md, 1.0) == 100  # the good frame behind them
    assert rs.recv(buf, md, 0.1) == 0 and md.error_code == RXMetadataErrorCode.bad_packet
    assert md.strerror() == "ERROR_CODE_BAD_PACKET"
    peer.send(_ramp(100, 100), 100, 1)
    assert rs.recv(buf, md, 1.0) == 100 and md.error_code == RXMetadataErrorCode.none
    assert rs.recv(buf, md, 0.05) == 0 and md.error_code == RXMetadataErrorCode.timeout
    assert rs.source.stats.bad_frames == 2


@contextlib.contextmanager
def _pair(addr: str, clock: str = "lockstep", extra_rx: str = "", extra_tx: str = ""):
    """An RX and a TX device on one address, closed however the test ends."""
    rx = vusrp.open(f"type=zmq,addr={addr},rate={RATE},noise_dbfs=off,clock={clock},{extra_rx}")
    tx = vusrp.open(f"type=zmq,addr={addr},rate={RATE},clock={clock},{extra_tx}")
    try:
        yield rx, tx
    finally:
        rx.close()
        tx.close()


def test_timed_stream_command_starts_at_its_time_and_a_past_time_is_late(free_port):
    with _pair(f"inproc://timed{free_port}") as (rx, tx):
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=1000, stream_now=False,
                                      time_spec=TimeSpec(0.001)))  # tick 1000
        md = TXMetadata(start_of_burst=True, end_of_burst=True)
        assert ts.send(_ramp(0, 3000), md, 2.0) == 3000
        rmd = RXMetadata()
        buf = np.zeros(5000, np.complex64)
        n = rs.recv(buf, rmd, 2.0)
        assert n == 1000 and rmd.end_of_burst and rmd.time_spec.get_real_secs() == pytest.approx(0.001)
        np.testing.assert_array_equal(buf[:1000], _ramp(1000, 1000))
        # a second timed command for 0.5 ms, but the next burst only starts at 10 ms: late
        rs.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=100, stream_now=False,
                                      time_spec=TimeSpec(0.0005)))
        md = TXMetadata(has_time_spec=True, time_spec=TimeSpec(0.01), start_of_burst=True, end_of_burst=True)
        assert ts.send(_ramp(0, 500), md, 2.0) == 500
        assert rs.recv(buf, rmd, 2.0) == 0
        assert rmd.error_code == RXMetadataErrorCode.late and rmd.strerror() == "ERROR_CODE_LATE_COMMAND"
        assert rs.recv(buf, rmd, 0.01) == 0 and rmd.error_code == RXMetadataErrorCode.timeout  # not streaming


def test_start_of_burst_time_spec_and_stop(free_port):
    with _pair(f"inproc://sob{free_port}") as (rx, tx):
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        md = TXMetadata(has_time_spec=True, time_spec=TimeSpec(2, 0.25), start_of_burst=True, end_of_burst=False)
        assert ts.send(_ramp(0, 400), md, 2.0) == 400
        rmd = RXMetadata()
        buf = np.zeros(300, np.complex64)
        assert rs.recv(buf, rmd, 2.0) == 300
        assert rmd.start_of_burst and not rmd.end_of_burst and rmd.has_time_spec
        assert rmd.time_spec.to_ticks(RATE) == 2_250_000
        assert rs.recv(buf, rmd, 0.2) == 100 and not rmd.start_of_burst
        assert rmd.time_spec.to_ticks(RATE) == 2_250_300 and rmd.error_code == RXMetadataErrorCode.none
        assert rx.get_time_now().to_ticks(RATE) == 2_250_400  # lockstep: device time follows the samples
        rs.issue_stream_cmd(StreamCMD(StreamMode.stop_cont))
        assert rs.recv(buf, rmd, 0.01) == 0 and rmd.error_code == RXMetadataErrorCode.timeout


def test_realtime_tx_that_falls_behind_reports_underflow_then_burst_ack(free_port):
    with _pair(f"inproc://under{free_port}", "realtime") as (rx, tx):
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        assert ts.send(_ramp(0, 1000), TXMetadata(start_of_burst=True), 1.0) == 1000
        event = TXAsyncMetadata()
        assert not ts.recv_async_msg(event, 0.01)  # nothing happened yet
        time.sleep(0.25)  # the application is late: 1000 samples are 1 ms, it comes back after 250 ms
        assert ts.send(_ramp(1000, 1000), TXMetadata(end_of_burst=True), 1.0) == 1000
        assert ts.recv_async_msg(event, 0.5) and event.event_code == TXMetadataEventCode.underflow
        assert ts.recv_async_msg(event, 0.5) and event.event_code == TXMetadataEventCode.burst_ack
        assert event.has_time_spec and event.time_spec.to_ticks(RATE) == 2000
        md, buf, got = RXMetadata(), np.zeros(4000, np.complex64), 0
        while not md.end_of_burst and got < 2000:  # take the burst, so the sender's close sees its ack
            got += rs.recv(buf, md, 1.0)


def _application(rx, tx, total: int) -> tuple[np.ndarray, list[int], int]:
    """The same radio code for either clock: stream a ramp, receive, check every sample by its time."""
    ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
    x = _ramp(0, total)
    rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))

    def send():
        for i, part in enumerate(np.array_split(x, 10)):
            ts.send(part, TXMetadata(start_of_burst=i == 0, end_of_burst=i == 9), 5.0)

    thread = threading.Thread(target=send)
    thread.start()
    md = RXMetadata()
    buf = np.zeros(4096, np.complex64)
    got, lost = [], 0
    while True:
        n = rs.recv(buf, md, 2.0)
        if md.error_code == RXMetadataErrorCode.overflow:
            lost += md.lost_samples
            continue
        if n:
            first = md.time_spec.to_ticks(RATE)
            np.testing.assert_array_equal(buf[:n], x[first:first + n])
            got.append(n)
        if md.end_of_burst or md.error_code == RXMetadataErrorCode.timeout:
            break
    thread.join(10)
    return x, got, lost


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_the_same_application_code_runs_under_both_clocks(free_port, clock):
    with _pair(f"inproc://clocks{free_port}", clock, extra_tx="spp=2000") as (rx, tx):
        x, got, lost = _application(rx, tx, 100_000)  # 0.1 s at 1 MS/s
        assert sum(got) + lost == x.size
        if clock == "lockstep":
            assert lost == 0


def test_issue_stream_cmd_on_the_device_reaches_its_streamers(free_port):
    with _pair(f"inproc://devcmd{free_port}") as (rx, tx):
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rx.issue_stream_cmd(StreamCMD(StreamMode.num_more, num_samps=10))
        assert ts.send(_ramp(0, 50), TXMetadata(), 2.0) == 50
        md = RXMetadata()
        buf = np.zeros(50, np.complex64)
        assert rs.recv(buf, md, 2.0) == 10 and not md.end_of_burst  # num_more: more to come, no EOB
        assert rs.get_max_num_samps() > 0 and ts.get_max_num_samps() > 0 and rs.get_num_channels() == 1


_EXITING_SENDER = """
import sys
import numpy as np
from vusrp.endpoint import EndpointOptions, StreamSender
addr, frames, eob = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1"
sender = StreamSender(addr, EndpointOptions(bind=True), rate_hz=1e6, spp=16384)
x = np.ones(16384, np.complex64)
for i in range(frames):
    assert sender.send(x, timeout_s=30.0, eob=eob and i == frames - 1) == x.size
sender.close()  # and exit at once: what is still in flight must arrive all the same
"""


def test_a_sender_process_that_exits_right_after_its_last_burst_loses_nothing(free_port):
    import subprocess
    import sys

    from vusrp.endpoint import EndpointOptions, StreamReceiver

    addr = f"tcp://127.0.0.1:{free_port}"
    frames = 1024  # 128 MiB: with this much in flight an unacknowledged close did lose the tail
    receiver = StreamReceiver(addr, EndpointOptions(bind=False), window=1 << 22)
    proc = subprocess.Popen([sys.executable, "-c", _EXITING_SENDER, addr, str(frames), "1"])
    try:
        got, eob = 0, False
        while not eob:
            frame = receiver.recv_frame(20.0)
            assert frame is not None, f"stream stalled after {got} samples"
            got += frame[1].shape[0]
            eob = bool(frame[0].flags & Flag.EOB)
        assert got == frames * 16384
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        receiver.close()
