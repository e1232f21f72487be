"""The two message layouts (inline and two-part) between real endpoints over real sockets.

A ``StreamSender`` sends frames of up to ``inline_bytes`` sample bytes inline (one part, wire
version 2) and larger ones in two parts (version 1). These tests check that a stream mixing
both arrives complete, in order and at the right times, that the layout follows the setting,
and that a receiver keeps reading version-1 frames and counts messages it must refuse.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
import zmq

from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender
from vusrp.wire import HEADER_SIZE, Flag, Format, FrameHeader, Kind, decode_frame, encode_frame

pytestmark = pytest.mark.timeout(60)


def _addr(transport: str, free_port: int) -> str:
    return f"tcp://127.0.0.1:{free_port}" if transport == "tcp" else f"inproc://layouts-{free_port}"


def _receive(rx: StreamReceiver, total: int) -> tuple[list[FrameHeader], np.ndarray]:
    headers, chunks, got = [], [], 0
    while got < total:
        frame = rx.recv_frame(10.0)
        assert frame is not None, f"stream stalled after {got} of {total} samples"
        headers.append(frame[0])
        chunks.append(np.array(frame[1]))
        got += frame[1].shape[0]
    return headers, np.concatenate(chunks)


@pytest.mark.parametrize("transport", ["inproc", "tcp"])
def test_a_stream_mixing_both_layouts_arrives_whole_in_order_and_on_time(rng, free_port, transport):
    addr = _addr(transport, free_port)
    ctx = zmq.Context() if transport == "inproc" else None
    sizes = rng.integers(0, 7000, size=60)
    x = (rng.standard_normal(int(sizes.sum())) + 1j * rng.standard_normal(int(sizes.sum()))).astype(np.complex64)
    with StreamSender(addr, EndpointOptions(bind=True, linger_ms=0), spp=5000, inline_bytes=8 * 2048,
                      context=ctx) as tx, \
            StreamReceiver(addr, EndpointOptions(bind=False), window=1 << 14, context=ctx) as rx:
        rx.start()
        tx.wait_credit(5.0)
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        sent = []

        def produce():  # a window of 2**14 samples: the sender waits for credit throughout
            for i, n in enumerate(sizes):
                # a time jump at every send: frames must carry their own times
                sent.append(tx.send(x[offsets[i]:offsets[i + 1]], time_ticks=10_000 * i, eob=i == len(sizes) - 1,
                                    timeout_s=10.0))

        thread = threading.Thread(target=produce)
        thread.start()
        headers, y = _receive(rx, x.shape[0])
        thread.join(10.0)
        assert tx.wait_acknowledged(10.0)
    if ctx is not None:
        ctx.term()
    assert sent == sizes.tolist()
    np.testing.assert_array_equal(y, x)  # nothing lost, nothing reordered
    send_of = np.repeat(np.arange(len(sizes)), sizes)
    tick_of = 10_000 * send_of + np.arange(x.shape[0]) - offsets[send_of]
    firsts = np.concatenate([[0], np.cumsum([h.num_samps for h in headers])])[:-1]
    assert [h.time_ticks for h in headers if h.num_samps] == tick_of[firsts[[h.num_samps > 0 for h in headers]]].tolist()
    assert [h.seq for h in headers] == list(range(len(headers)))
    inline = [h for h in headers if h.flags & Flag.INLINE]
    assert inline and all(h.num_samps <= 2048 for h in inline)
    assert all(h.num_samps > 2048 for h in headers if not h.flags & Flag.INLINE)
    assert rx.stats.samples == x.shape[0] and rx.stats.bad_frames == 0 and rx.stats.out_of_sequence == 0


@pytest.mark.parametrize("inline_bytes, n, parts", [(0, 10, 2), (80, 10, 1), (79, 10, 2), (0, 0, 2), (16, 0, 1),
                                                    (1 << 14, 4096, 2), (1 << 15, 4096, 1)])
def test_the_layout_follows_inline_bytes(free_port, inline_bytes, n, parts):
    ctx = zmq.Context()
    addr = f"inproc://layout-{free_port}"
    peer = ctx.socket(zmq.DEALER)
    peer.linger = 0
    peer.rcvtimeo = peer.sndtimeo = 5000  # a missing frame fails the test, not hangs it
    peer.connect(addr)
    with StreamSender(addr, EndpointOptions(bind=True, linger_ms=0), inline_bytes=inline_bytes, context=ctx) as tx:
        peer.send(encode_frame(FrameHeader(kind=Kind.CREDIT, num_samps=1 << 20))[0])
        tx.wait_credit(5.0)
        x = np.arange(n, dtype=np.complex64)
        tx.send(x, eob=True)
        message = peer.recv_multipart()
        header, y = decode_frame(message)
    peer.close()
    ctx.term()
    assert len(message) == parts
    assert message[0][4] == (2 if parts == 1 else 1)  # the lowest wire version that expresses it
    assert len(message[0]) == HEADER_SIZE + (8 * n if parts == 1 else 0)
    assert bool(header.flags & Flag.INLINE) == (parts == 1) and header.flags & Flag.EOB
    np.testing.assert_array_equal(y, x)


def test_sc16_inline_and_two_part_frames_round_trip(rng, free_port):
    addr = f"inproc://sc16-{free_port}"
    ctx = zmq.Context()
    x = rng.integers(-32768, 32768, size=(9000, 2), dtype=np.int16)
    with StreamSender(addr, EndpointOptions(bind=True, linger_ms=0), fmt="sc16", spp=6000, inline_bytes=4 * 3000,
                      context=ctx) as tx, \
            StreamReceiver(addr, EndpointOptions(bind=False), context=ctx) as rx:
        rx.start()
        tx.wait_credit(5.0)
        tx.send(x, eob=True)  # frames of 6000 (two-part) and 3000 (inline) samples
        headers, chunks = [], []
        for _ in range(2):
            header, y = rx.recv_frame(5.0)
            headers.append(header)
            chunks.append(np.array(y))
    ctx.term()
    assert [bool(h.flags & Flag.INLINE) for h in headers] == [False, True]
    assert all(h.fmt == Format.SC16 for h in headers)
    np.testing.assert_array_equal(np.concatenate(chunks), x)


def test_unowned_and_strided_input_is_sent_as_it_was_at_the_call(free_port):
    addr = f"inproc://unowned-{free_port}"
    ctx = zmq.Context()
    base = np.arange(40000, dtype=np.complex64)
    with StreamSender(addr, EndpointOptions(bind=True, linger_ms=0), spp=20000, context=ctx) as tx, \
            StreamReceiver(addr, EndpointOptions(bind=False), context=ctx) as rx:
        rx.start()
        tx.wait_credit(5.0)
        small, large = base[:1000:2], base[::2]  # strided: one inline frame, one two-part frame
        tx.send(small)
        tx.send(large)
        base[:] = -1  # the caller reuses its buffer at once, as UHD allows
        _, y_small = rx.recv_frame(5.0)
        _, y_large = rx.recv_frame(5.0)
        np.testing.assert_array_equal(y_small, np.arange(0, 1000, 2))
        np.testing.assert_array_equal(y_large, np.arange(0, 40000, 2))
    ctx.term()


def test_an_owned_two_part_frame_over_inproc_is_a_read_only_view_of_the_senders_buffer(free_port):
    addr = f"inproc://view-{free_port}"
    ctx = zmq.Context()
    x = np.arange(65536, dtype=np.complex64)
    with StreamSender(addr, EndpointOptions(bind=True, linger_ms=0), spp=65536, context=ctx) as tx, \
            StreamReceiver(addr, EndpointOptions(bind=False), context=ctx) as rx:
        rx.start()
        tx.wait_credit(5.0)
        tx.send(x, owned=True)
        _, y = rx.recv_frame(5.0)
        assert not y.flags.writeable
        with pytest.raises(ValueError):
            y[0] = 7  # would have written into the sender's array
        del y
    ctx.term()
    assert x[0] == 0


def test_a_receiver_reads_version_1_frames_and_refuses_bad_part_counts_once_each(free_port):
    addr = f"tcp://127.0.0.1:{free_port}"
    ctx = zmq.Context()
    peer = ctx.socket(zmq.DEALER)
    peer.linger = 0
    peer.rcvtimeo = peer.sndtimeo = 5000  # a missing frame fails the test, not hangs it
    peer.bind(addr)
    x = np.arange(8, dtype=np.complex64)
    with StreamReceiver(addr, EndpointOptions(bind=False), context=ctx) as rx:
        rx.start()
        assert decode_frame([peer.recv()])[0].kind == Kind.CREDIT
        v1 = encode_frame(FrameHeader(num_samps=8, seq=0, time_ticks=0, rate_hz=2e6), x)
        inline = encode_frame(FrameHeader(flags=Flag.INLINE, num_samps=8, seq=1, time_ticks=8, rate_hz=2e6), x)
        peer.send_multipart(v1)
        peer.send_multipart(v1 + [b"extra", b"parts"])  # four parts: one bad frame
        peer.send_multipart(inline + [b""])  # an inline frame with a second part: one bad frame
        peer.send_multipart(inline)
        got = [rx.recv_frame(5.0) for _ in range(2)]
        assert rx.recv_frame(0.2) is None
        assert rx.stats.bad_frames == 2 and "an INLINE frame has one part" in rx.stats.last_error
        assert [h.seq for h, _ in got] == [0, 1] and rx.stats.frames == 2 and rx.stats.out_of_sequence == 0
        for _, y in got:
            np.testing.assert_array_equal(y, x)
    peer.close()
    ctx.term()


@pytest.mark.parametrize("inline_bytes", [0, 1 << 14])
def test_realtime_drops_of_either_layout_are_counted_exactly(free_port, inline_bytes):
    addr = f"inproc://rt-{free_port}-{inline_bytes}"
    ctx = zmq.Context()
    with StreamSender(addr, EndpointOptions(bind=True, clock="realtime", hwm=2, linger_ms=0), rate_hz=1e9,
                      spp=1024, inline_bytes=inline_bytes, context=ctx) as tx, \
            StreamReceiver(addr, EndpointOptions(bind=False, hwm=2), context=ctx) as rx:
        rx.start()
        x = np.ones(1024 * 200, np.complex64)
        assert tx.send(x) == x.shape[0]  # far faster than anyone reads: most frames are dropped
        tx.send(np.ones(1024, np.complex64), eob=True)  # a frame that carries the last loss, if any
        received = lost = 0
        for _ in range(2):
            while True:
                frame = rx.recv_frame(0.5)
                if frame is None:
                    break
                received += frame[1].shape[0]
                lost += frame[0].lost_samps
                assert bool(frame[0].flags & Flag.INLINE) == bool(inline_bytes)
            # if the last frame was dropped too, its loss is owed in an empty GAP+EOB frame that
            # the sender's next call sends (here: waiting for the acknowledgement)
            tx.wait_acknowledged(0.2)
        assert tx._eob_owed is None
    ctx.term()
    assert tx.stats.lost_samples > 0
    assert received + tx.stats.lost_samples == x.shape[0] + 1024
    assert lost == tx.stats.lost_samples - tx._pending_lost  # every drop reported downstream, exactly
