"""The endpoints' hot-path shortcuts behave exactly like the general code they replace.

* Credit frames are packed directly rather than through ``FrameHeader`` + ``encode_frame`` +
  ``send_multipart``: the bytes on the wire must be the same.
* Sends go to pyzmq's compiled ``send``, skipping the ``zmq.Socket.send`` wrapper, but only for a
  socket whose class does not override ``send``.
* A lockstep sender that runs short reads credit frames only until it has enough (no read that
  finds the queue empty, a costly ``zmq.Again``), except that an EOB acknowledgement drains the
  queue: streams stay lossless and every burst is acknowledged, small windows and many short
  bursts included.
* A realtime sender polls before reading credit (it reads it all the same).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zmq

from vusrp import endpoint
from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender
from vusrp.wire import Flag, FrameHeader, Kind, decode_frame, encode_frame

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize("count,flags", [(1, 0), (1 << 20, 0), (12345, int(Flag.EOB)), (0, int(Flag.EOB)),
                                         (0xFFFFFFFF, 0), ((1 << 33) + 7, int(Flag.EOB))])
def test_credit_frames_are_byte_for_byte_what_encode_frame_writes(free_port, count, flags):
    addr = f"inproc://fastpath-credit-{free_port}"
    ctx = zmq.Context()
    peer = ctx.socket(zmq.DEALER)
    peer.linger = 0
    peer.rcvtimeo = 5000
    peer.bind(addr)
    try:
        with StreamReceiver(addr, EndpointOptions(bind=False), window=1, context=ctx) as rx:
            rx.start()
            assert peer.recv_multipart() == encode_frame(FrameHeader(kind=Kind.CREDIT, num_samps=1))
            rx._grant(count, flags)
            expected, left, first = [], count, True
            while left > 0 or first:  # grants above 2**32 - 1 go as several frames, the flags on the first
                step = min(left, 0xFFFFFFFF)
                expected.append(encode_frame(FrameHeader(kind=Kind.CREDIT, flags=flags if first else 0,
                                                         num_samps=step)))
                left -= step
                first = False
            got = [peer.recv_multipart() for _ in expected]
            assert got == expected
            for parts in got:
                assert decode_frame(parts)[0].kind == Kind.CREDIT
            with pytest.raises(zmq.Again):
                peer.recv(zmq.NOBLOCK)
    finally:
        peer.close()
        ctx.term()


def test_the_compiled_send_is_used_only_where_the_socket_class_keeps_pyzmqs_send():
    ctx = zmq.Context()
    calls = []

    class Overriding(zmq.Socket):
        def send(self, data, flags=0, copy=True, track=False, **kwargs):
            calls.append(bytes(memoryview(data)))
            return super().send(data, flags, copy, track, **kwargs)

    plain = ctx.socket(zmq.PAIR)
    own = Overriding(ctx, zmq.PAIR)
    peer_a, peer_b = ctx.socket(zmq.PAIR), ctx.socket(zmq.PAIR)
    for sock in (plain, own, peer_a, peer_b):  # a lost message fails the test, not hangs it
        sock.rcvtimeo = sock.sndtimeo = 5000
    try:
        plain.bind("inproc://fastpath-plain")
        peer_a.connect("inproc://fastpath-plain")
        own.bind("inproc://fastpath-own")
        peer_b.connect("inproc://fastpath-own")
        fast = endpoint._send_method(plain)
        assert fast.__func__ is zmq.backend.Socket.send and fast.__self__ is plain
        fast(b"hello", zmq.SNDMORE)
        fast(np.arange(20000, dtype=np.complex64), 0, False)  # zero-copy, above the copy threshold
        parts = peer_a.recv_multipart()
        assert parts[0] == b"hello" and np.array_equal(np.frombuffer(parts[1], np.complex64), np.arange(20000))
        kept = endpoint._send_method(own)
        kept(b"mine")
        assert calls == [b"mine"] and peer_b.recv() == b"mine"
    finally:
        for sock in (plain, own, peer_a, peer_b):
            sock.close(0)
        ctx.term()


def _pair(addr: str, ctx, window: int, spp: int, clock: str = "lockstep"):
    tx = StreamSender(addr, EndpointOptions(bind=True, linger_ms=2000, clock=clock), spp=spp, context=ctx)
    rx = StreamReceiver(addr, EndpointOptions(bind=False), window=window, context=ctx)
    return tx, rx


@pytest.mark.parametrize("transport", ["inproc", "tcp"])
@pytest.mark.parametrize("window,spp", [(1000, 300), (700, 4096), (1 << 14, 2048)])
def test_a_lockstep_stream_with_a_small_window_stays_lossless_and_in_order(free_port, transport, window, spp):
    addr = f"tcp://127.0.0.1:{free_port}" if transport == "tcp" else f"inproc://fastpath-window-{free_port}"
    ctx = zmq.Context()
    x = (np.arange(50_000) * (1 + 1j)).astype(np.complex64)
    tx, rx = _pair(addr, ctx, window, spp)
    try:
        rx.start()
        tx.wait_credit(5.0)
        sent = []
        producer = threading.Thread(target=lambda: sent.extend(
            tx.send(x[i:i + 3000], eob=i + 3000 >= x.shape[0], timeout_s=10.0) for i in range(0, x.shape[0], 3000)))
        producer.start()
        chunks, got = [], 0
        while got < x.shape[0]:
            frame = rx.recv_frame(10.0)
            assert frame is not None, f"stalled after {got} samples"
            header, samples = frame
            assert 0 < header.num_samps <= min(spp, window)
            chunks.append(np.array(samples))
            got += samples.shape[0]
        producer.join(10.0)
        assert sum(sent) == x.shape[0]
        np.testing.assert_array_equal(np.concatenate(chunks), x)
        assert rx.stats.out_of_sequence == rx.stats.bad_frames == tx.stats.bad_frames == 0
        assert tx.wait_acknowledged(5.0)
        tx.wait_credit(0)
        assert tx.credit == window  # every sample granted came back: nothing lost in the accounting
    finally:
        tx.close()
        rx.close()
        ctx.term()


@pytest.mark.parametrize("window,bursts", [(1 << 22, 800), (1 << 22, 3000), (2000, 2500), (30, 300)])
def test_many_short_bursts_are_all_acknowledged(free_port, window, bursts):
    """One EOB acknowledgement per burst, the sender running short of credit throughout or never.

    3000 bursts in a window that never runs short: past the lockstep high-water mark (1000) the
    acknowledgements would fill the sender's queue if it did not read them every
    ``ACK_DRAIN_BURSTS``; before that drain an acknowledgement that found the queue full lost
    its EOB flag and the sender's close waited out its linger time.
    """
    addr = f"inproc://fastpath-bursts-{free_port}"
    ctx = zmq.Context()
    tx, rx = _pair(addr, ctx, window=window, spp=1024)
    try:
        rx.start()
        tx.wait_credit(5.0)
        burst = np.ones(10, np.complex64)
        producer = threading.Thread(target=lambda: [tx.send(burst, sob=True, eob=True, timeout_s=10.0)
                                                    for _ in range(bursts)])
        producer.start()
        for _ in range(bursts):
            frame = rx.recv_frame(10.0)
            assert frame is not None and frame[0].flags & Flag.EOB
        producer.join(10.0)
        assert tx.bursts_sent == bursts
        assert tx.wait_acknowledged(5.0) and tx.bursts_acked == bursts
        tx.wait_credit(0)
        assert tx.credit == window
    finally:
        tx.close()
        rx.close()
        ctx.term()


def test_a_realtime_sender_still_reads_the_credit_it_is_granted(free_port):
    addr = f"inproc://fastpath-realtime-{free_port}"
    ctx = zmq.Context()
    tx, rx = _pair(addr, ctx, window=4096, spp=1024, clock="realtime")
    try:
        tx.rate_hz = 1e8  # paced, but fast
        rx.start()
        x = np.ones(1024, np.complex64)
        got = 0
        for i in range(40):
            tx.send(x)
            frame = rx.recv_frame(5.0)
            assert frame is not None
            got += frame[1].shape[0]
        assert got == 40 * 1024 and tx.stats.lost_samples == 0
        assert tx.stats.credits >= 2  # the first window, and grants as frames were consumed
        assert tx.stats.bad_frames == 0
    finally:
        tx.close(0)
        rx.close()
        ctx.term()


def test_an_acknowledgement_that_finds_the_queue_full_is_sent_later(free_port, monkeypatch):
    """A sender that does not read its acknowledgements (drain turned off) lets 3000 of them pile
    up past the high-water mark (over inproc the two ends' 1000 each); the receiver keeps those it
    could not send, with their EOB flag, and sends them once the sender has read the queue: every
    burst is acknowledged."""
    import vusrp.endpoint as endpoint

    monkeypatch.setattr(endpoint, "ACK_DRAIN_BURSTS", 1 << 30)
    addr = f"inproc://fastpath-owed-{free_port}"
    ctx = zmq.Context()
    tx, rx = _pair(addr, ctx, window=1 << 22, spp=1024)
    bursts = 3000
    try:
        rx.start()
        tx.wait_credit(5.0)
        burst = np.ones(10, np.complex64)
        frames = []
        consumer = threading.Thread(target=lambda: frames.extend(rx.recv_frame(10.0) for _ in range(bursts)))
        consumer.start()
        for _ in range(bursts):
            tx.send(burst, sob=True, eob=True, timeout_s=10.0)
        consumer.join(20.0)
        assert len(frames) == bursts and all(f is not None and f[0].flags & Flag.EOB for f in frames)
        assert tx.bursts_acked == 0 and rx._acks_owed > 0  # the queue did fill
        done = threading.Event()
        receiver = threading.Thread(target=lambda: [rx.recv_frame(0.05) for _ in iter(done.is_set, True)])
        receiver.start()
        try:
            assert tx.wait_acknowledged(10.0) and tx.bursts_acked == bursts
        finally:
            done.set()
            receiver.join(5.0)
        assert rx._acks_owed == 0
        tx.wait_credit(0)
        assert tx.credit == 1 << 22
    finally:
        tx.close()
        rx.close()
        ctx.term()


def test_credit_comes_back_in_half_window_batches(free_port):
    """The receiver returns credit once it owes half its window (RFC 1122's receiver-side
    silly-window avoidance), not every eighth: a consumer of 8 frames of an eighth of the window
    each sends the sender 2 credit frames after the first window, not 8."""
    addr = f"inproc://fastpath-halfwindow-{free_port}"
    ctx = zmq.Context()
    window, spp = 8192, 1024
    tx, rx = _pair(addr, ctx, window=window, spp=spp)
    try:
        rx.start()
        tx.wait_credit(5.0)
        assert tx.stats.credits == 1 and tx.credit == window
        x = np.ones(spp, np.complex64)
        for k in range(8):
            assert tx.send(x, timeout_s=5.0) == spp
            frame = rx.recv_frame(5.0)
            assert frame is not None and frame[1].shape[0] == spp
            del frame
        rx.recv_frame(0)   # returns what the last frame owed (nothing more is queued)
        assert tx.wait_credit(5.0)
        deadline = time.monotonic() + 5.0
        while tx.credit < window and time.monotonic() < deadline:
            tx.wait_credit(0.05)
        assert tx.credit == window
        assert tx.stats.credits == 1 + 2
    finally:
        tx.close(0)
        rx.close()
        ctx.term()
