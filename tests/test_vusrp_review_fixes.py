"""Regression tests for four review findings in the vusrp endpoints and TX streamer.

* ``set_tx_rate`` while streaming keeps the stream time continuous (the sample count is rescaled
  to the new rate, and realtime pacing is re-anchored), instead of sending time backwards.
* A bind to any unspecified address (``tcp://0:P``, ``0.0.0.00``, ``[::0]``, ``[::ffff:0.0.0.0]``
  ...) is refused like ``*``/``0.0.0.0``/``[::]`` unless the caller allows wildcards.
* A realtime sender that drops the end of a burst still tells the receiver exactly how many
  samples it lost, with an empty ``GAP``+``EOB`` frame retried until it gets through.
* ``StreamReceiver.discard`` acknowledges the bursts it drops, so the sender's ``close`` does not
  stall for its linger time.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
import zmq

import vusrp
from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender
from vusrp.errors import SecurityError
from vusrp.frontend import TxFrontEnd
from vusrp.security import check_bind_address, is_loopback_address
from vusrp.tx import TXStreamer
from vusrp.types import StreamArgs, TXMetadata
from vusrp.wire import Flag

__all__: list[str] = []

pytestmark = pytest.mark.timeout(60)


def _frames(rx: StreamReceiver, timeout_s: float = 0.3) -> list:
    """Every frame *rx* gets until none arrives for *timeout_s* (headers and sample counts)."""
    got = []
    while (frame := rx.recv_frame(timeout_s)) is not None:
        got.append((frame[0], frame[1].shape[0]))
    return got


# --- 1. set_tx_rate while streaming ---------------------------------------------------------------

def test_set_tx_rate_while_streaming_keeps_the_stream_time_continuous(free_port):
    addr = f"inproc://review-txrate-{free_port}"
    tx = vusrp.open(f"type=zmq,addr={addr},rate=1e6")
    rx = StreamReceiver(addr)
    try:
        ts = tx.get_tx_stream(StreamArgs("fc32"))
        rx.start()  # the first credit
        md = TXMetadata()
        assert ts.send(np.zeros(1000, np.complex64), md, 2.0) == 1000  # 1 ms at 1 MS/s
        tx.set_tx_rate(2e6)
        assert ts.send(np.zeros(10, np.complex64), md, 2.0) == 10  # continues: no time_spec
        got = _frames(rx)
        assert [h.time_ticks for h, _ in got] == [0, 2000]
        assert got[-1][0].rate_hz == 2e6
        assert got[-1][0].time_ticks / got[-1][0].rate_hz == pytest.approx(1000 / 1e6)
        assert tx.get_time_now().get_real_secs() == pytest.approx(2010 / 2e6)  # the lockstep clock too
    finally:
        rx.close()
        tx.close()


def test_a_sender_rate_change_rescales_its_ticks_and_re_anchors_pacing(free_port):
    addr = f"inproc://review-pace-{free_port}"
    ctx = zmq.Context()
    with StreamSender(addr, EndpointOptions(bind=True, clock="realtime", linger_ms=0), rate_hz=1e9, spp=100,
                      context=ctx) as tx:
        tx.send(np.zeros(1000, np.complex64))  # nobody connected: dropped, but the time moves on
        assert tx.next_ticks == 1000 and tx._pace_origin is not None
        wall0, ticks0 = tx._pace_origin
        due_before = wall0 + (tx.next_ticks - ticks0) / tx.rate_hz  # when the next sample is due
        tx.rate_hz = 2e9
        assert tx.next_ticks == 2000
        wall1, ticks1 = tx._pace_origin
        assert wall1 + (tx.next_ticks - ticks1) / tx.rate_hz == pytest.approx(due_before, abs=1e-12)
        tx.set_rate(2e9)  # no change: nothing moves
        assert tx.next_ticks == 2000
        with pytest.raises(vusrp.errors.ConfigError):
            tx.set_rate(0.0)
    ctx.term()


class _Sink:
    """A frame sink with no rate setter of its own (as ``GrSink``/``SigMFSink``)."""

    def __init__(self) -> None:
        self.rate_hz, self.center_freq_hz, self.next_ticks, self.sent = 1e6, 0.0, 0, []

    def send(self, samples, *, time_ticks=None, sob=False, eob=False, timeout_s=None, owned=False) -> int:
        self.sent.append((self.next_ticks, self.rate_hz))
        self.next_ticks += samples.shape[0]
        return samples.shape[0]

    def close(self) -> None:
        pass


def test_the_tx_streamer_rescales_the_ticks_of_any_sink():
    rate = [1e6]
    sink = _Sink()
    ts = TXStreamer(sink, StreamArgs("fc32"), TxFrontEnd(0.0, 0.0), lambda: rate[0], lambda: 0.0)
    ts.send(np.zeros(1000, np.complex64), TXMetadata())
    rate[0] = 4e6
    ts.send(np.zeros(10, np.complex64), TXMetadata())
    assert sink.sent == [(0, 1e6), (4000, 4e6)]


# --- 2. wildcard binds in any spelling ------------------------------------------------------------

@pytest.mark.parametrize("addr", ["tcp://0:5555", "tcp://0.0.0.00:5555", "tcp://0.0:5555", "tcp://0x0:5555",
                                  "tcp://00:5555", "tcp://[0:0:0:0:0:0:0:0]:5555", "tcp://[::0]:5555",
                                  "tcp://[::0.0.0.0]:5555", "tcp://[::ffff:0.0.0.0]:5555", "tcp://0.0.0.0%lo:5555",
                                  "tcp://[::%lo]:5555"])
def test_every_spelling_of_an_unspecified_address_is_a_wildcard(addr):
    with pytest.raises(SecurityError, match="allow_wildcard"):
        check_bind_address(addr)
    check_bind_address(addr, allow_wildcard=True)


def test_a_sender_refuses_a_short_form_wildcard(free_port):
    with pytest.raises(SecurityError, match="allow_wildcard"):
        StreamSender(f"tcp://0:{free_port}", EndpointOptions(bind=True, linger_ms=0)).close()


@pytest.mark.parametrize("addr", ["tcp://localhost:5555", "tcp://lo:5555", "tcp://eth0:5555", "tcp://127.1:5555",
                                  "tcp://10.0.0.1:5555", "tcp://[::1]:5555", "tcp://my-host.example:5555"])
def test_hostnames_interfaces_and_addresses_are_not_wildcards(addr):
    check_bind_address(addr)  # (a warning for the ones other hosts can reach)


def test_short_loopback_forms_are_loopback():
    assert is_loopback_address("tcp://127.1:1") and is_loopback_address("tcp://[::ffff:127.0.0.1]:1")
    assert not is_loopback_address("tcp://0:1") and not is_loopback_address("tcp://eth0:1")


# --- 3. realtime losses at the end of a burst -----------------------------------------------------

def _realtime_pair(addr: str, ctx: zmq.Context, inline_bytes: int = 16384) -> tuple[StreamSender, StreamReceiver]:
    tx = StreamSender(addr, EndpointOptions(bind=True, clock="realtime"), rate_hz=2e6, spp=1000, context=ctx,
                      inline_bytes=inline_bytes)
    rx = StreamReceiver(addr, EndpointOptions(bind=False, clock="realtime"), context=ctx)
    rx.start()
    return tx, rx


@pytest.mark.parametrize("inline_bytes", [0, 16384])  # the empty frame in two parts, or inline
def test_a_dropped_end_of_burst_still_reports_the_exact_loss(free_port, inline_bytes):
    ctx = zmq.Context()
    tx, rx = _realtime_pair(f"inproc://review-rt-{free_port}-{inline_bytes}", ctx, inline_bytes)
    try:
        x = np.ones(100_000, np.complex64)
        assert tx.send(x, eob=True) == x.size  # 100 frames into a receiver that reads none: most dropped
        assert tx.stats.lost_samples > 0
        got = _frames(rx)
        assert not any(h.flags & Flag.EOB for h, _ in got)  # the EOB frame found the queue full
        assert not tx.wait_acknowledged(0.0)  # retries the end of the burst (the queue has room now)
        got += _frames(rx)
        last, n = got[-1]
        assert n == 0 and last.flags & Flag.EOB and last.flags & Flag.GAP
        assert bool(last.flags & Flag.INLINE) == bool(inline_bytes)
        assert last.time_ticks == x.size  # the time after the lost samples
        assert rx.stats.samples + rx.stats.lost_samples == x.size
        assert rx.stats.lost_samples == tx.stats.lost_samples and tx._pending_lost == 0
        assert rx.stats.out_of_sequence == 0
        assert tx.wait_acknowledged(5.0) and tx.bursts_acked == tx.bursts_sent == 1
    finally:
        tx.close(0)
        rx.close()
        ctx.term()


def test_the_end_of_a_dropped_burst_goes_before_the_next_burst(free_port):
    ctx = zmq.Context()
    tx, rx = _realtime_pair(f"inproc://review-rt-next-{free_port}", ctx)
    try:
        tx.send(np.ones(50_000, np.complex64), eob=True)
        _frames(rx)
        tx.send(np.ones(500, np.complex64), time_ticks=80_000, sob=True, eob=True)  # a new burst, later
        got = _frames(rx)
        assert [(h.time_ticks, n, h.flags & (Flag.SOB | Flag.EOB)) for h, n in got] == \
            [(50_000, 0, Flag.EOB), (80_000, 500, Flag.SOB | Flag.EOB)]
        assert rx.stats.samples + rx.stats.lost_samples == 50_500 and rx.stats.out_of_sequence == 0
        assert tx.wait_acknowledged(5.0) and tx.bursts_sent == 2
    finally:
        tx.close(0)
        rx.close()
        ctx.term()


def test_close_reports_the_loss_of_a_stream_that_ends_without_eob(free_port, caplog):
    ctx = zmq.Context()
    tx, rx = _realtime_pair(f"inproc://review-rt-close-{free_port}", ctx)
    got = []

    def read() -> None:
        for _ in range(100):  # bounded: 100 reads of at most 0.1 s
            frame = rx.recv_frame(0.1)
            if frame is not None:
                got.append((frame[0], frame[1].shape[0]))
                if frame[0].flags & Flag.EOB:
                    return

    try:
        tx.send(np.ones(50_000, np.complex64))  # no EOB: the loss at the end waits for a next frame
        reader = threading.Thread(target=read)
        reader.start()
        with caplog.at_level("WARNING", logger="vusrp.endpoint"):
            tx.close()  # the stream ends here: the loss goes out with an EOB, acknowledged
        reader.join(15)
        assert "acknowledgement" not in caplog.text and "never reported" not in caplog.text
        assert got[-1][1] == 0 and got[-1][0].flags & Flag.EOB and got[-1][0].flags & Flag.GAP
        assert rx.stats.samples + rx.stats.lost_samples == 50_000
    finally:
        tx.close(0)
        rx.close()
        ctx.term()


# --- 4. discard acknowledges the bursts it drops --------------------------------------------------

def test_discard_acknowledges_the_bursts_it_drops(free_port):
    addr = f"inproc://review-discard-{free_port}"
    ctx = zmq.Context()
    window = 8192
    tx = StreamSender(addr, EndpointOptions(bind=True, linger_ms=0), rate_hz=1e6, context=ctx)
    rx = StreamReceiver(addr, window=window, context=ctx)
    try:
        rx.start()
        assert tx.send(np.ones(1000, np.complex64), eob=True, timeout_s=5.0) == 1000
        assert tx.send(np.ones(10, np.complex64), eob=True, timeout_s=5.0) == 10
        assert rx.socket.poll(5000)  # over inproc both frames are queued once the first is
        assert rx.discard() == 2
        assert tx.wait_acknowledged(5.0)  # without another recv_frame on the receiver
        assert tx.bursts_acked == tx.bursts_sent == 2
        tx._take_credit(0)
        assert tx.credit == window  # all the credit came back, no more
    finally:
        tx.close(0)
        rx.close()
        ctx.term()
