"""Transport benchmark: vusrp endpoints against raw pyzmq moving the same bytes, same run.

``throughput(transport, spp, ...)`` streams fc32 frames of *spp* samples from a sender
thread to a receiver in this thread, through either raw pyzmq ``DEALER`` sockets (one part
per message, zero-copy, no header, no flow control: the upper bound) or vusrp's
``StreamSender``/``StreamReceiver`` in lockstep (header, validation, credit). Every
received sample is counted, so "lossless" is checked, not assumed. ``latency`` times
one frame's trip, ping-pong style, for both.
"""

from __future__ import annotations

import itertools
import os
import statistics
import tempfile
import threading
import time
from dataclasses import asdict, dataclass

import numpy as np
import zmq

from .endpoint import EndpointOptions, StreamReceiver, StreamSender
from .wire import HEADER_SIZE

__all__ = ["BenchResult", "throughput", "compare", "latency", "run_suite", "TRANSPORTS"]

TRANSPORTS = ("inproc", "ipc", "tcp")
_counter = itertools.count()


@dataclass
class BenchResult:
    """One measurement."""

    transport: str
    spp: int
    impl: str  # "raw" or "vusrp"
    msps: float  # million fc32 samples per second
    gbytes_per_s: float
    samples: int
    received: int

    def to_dict(self) -> dict:
        return asdict(self)


def _address(transport: str, port_hint: int | None = None) -> str:
    n = next(_counter)
    if transport == "inproc":
        return f"inproc://vusrp-bench-{os.getpid()}-{n}"
    if transport == "ipc":
        return f"ipc://{tempfile.gettempdir()}/vusrp-bench-{os.getpid()}-{n}.sock"
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def _raw(addr: str, payload: np.ndarray, frames: int) -> tuple[float, int]:
    ctx = zmq.Context.instance() if addr.startswith("inproc") else zmq.Context()
    tx, rx = ctx.socket(zmq.DEALER), ctx.socket(zmq.DEALER)
    for s in (tx, rx):
        s.linger = 0
    tx.bind(addr)
    rx.connect(addr)

    def send():
        for _ in range(frames):
            tx.send(payload, copy=False)

    # handshake so connection set-up is not timed
    tx.send(b"x")
    rx.recv()
    start = time.perf_counter()
    thread = threading.Thread(target=send)
    thread.start()
    received = 0
    for _ in range(frames):
        frame = rx.recv(copy=False)
        received += len(frame.buffer) // 8
    elapsed = time.perf_counter() - start
    thread.join()
    tx.close()
    rx.close()
    if ctx is not zmq.Context.instance():
        ctx.term()
    return elapsed, received


def _vusrp(addr: str, payload: np.ndarray, frames: int) -> tuple[float, int]:
    spp = payload.size
    # one context for both ends, exactly as the raw baseline has (one IO thread)
    ctx = zmq.Context.instance() if addr.startswith("inproc") else zmq.Context()
    sender = StreamSender(addr, EndpointOptions(bind=True, linger_ms=0), rate_hz=1e6, spp=spp, context=ctx)
    receiver = StreamReceiver(addr, EndpointOptions(bind=False, linger_ms=0), window=max(1 << 22, 16 * spp),
                              context=ctx)
    receiver.start()
    sender.wait_credit(5.0)

    def send():
        for _ in range(frames):
            sender.send(payload, owned=True)

    start = time.perf_counter()
    thread = threading.Thread(target=send)
    thread.start()
    received = 0
    while received < frames * spp:
        got = receiver.recv_frame(10.0)
        if got is None:
            break
        received += got[1].shape[0]
    elapsed = time.perf_counter() - start
    thread.join()
    sender.close(0)
    receiver.close(0)
    if ctx is not zmq.Context.instance():
        ctx.term()
    return elapsed, received


def _sender_main(impl: str, addr: str, spp: int, frames: int) -> None:
    """The sending process: raw DEALER or a vusrp StreamSender, binding *addr*."""
    payload = (np.arange(spp) % 1000).astype(np.complex64)
    ctx = zmq.Context()
    if impl == "raw":
        sock = ctx.socket(zmq.DEALER)
        sock.linger = 5000
        sock.bind(addr)
        sock.recv()  # the receiver says hello: start
        for _ in range(frames):
            sock.send(payload, copy=False)
        sock.recv()  # the receiver has everything
        sock.close()
    else:
        sender = StreamSender(addr, EndpointOptions(bind=True, linger_ms=5000), rate_hz=1e6, spp=spp, context=ctx)
        sender.wait_credit(30.0)
        for _ in range(frames):
            sender.send(payload, owned=True, timeout_s=30.0)
        sender.close()
    ctx.term()


def _receive_from_process(impl: str, addr: str, spp: int, frames: int) -> tuple[float, int]:
    import multiprocessing

    proc = multiprocessing.get_context("spawn").Process(target=_sender_main, args=(impl, addr, spp, frames))
    proc.start()
    ctx = zmq.Context()
    received = 0
    try:
        if impl == "raw":
            sock = ctx.socket(zmq.DEALER)
            sock.linger = 0
            sock.connect(addr)
            sock.send(b"go")
            sock.recv(copy=False)
            start = time.perf_counter()
            received = spp
            for _ in range(frames - 1):
                received += len(sock.recv(copy=False).buffer) // 8
            elapsed = time.perf_counter() - start
            sock.send(b"done")
            sock.close()
        else:
            receiver = StreamReceiver(addr, EndpointOptions(bind=False, linger_ms=0), window=max(1 << 22, 16 * spp),
                                      context=ctx)
            got = receiver.recv_frame(60.0)
            start = time.perf_counter()
            received = got[1].shape[0] if got else 0
            while received < frames * spp:
                got = receiver.recv_frame(10.0)
                if got is None:
                    break
                received += got[1].shape[0]
            elapsed = time.perf_counter() - start
            receiver.close(0)
    finally:
        proc.join(60)
        if proc.is_alive():
            proc.kill()
            proc.join()
        ctx.term()
    # the first frame only starts the clock
    return elapsed, received - spp


def throughput(transport: str, spp: int, total_samples: int = 1 << 24, impl: str = "vusrp",
               repeats: int = 3) -> BenchResult:
    """Best of *repeats* runs moving *total_samples* fc32 samples in frames of *spp*.

    ``ipc`` and ``tcp`` run the sender in another process (as TX and RX run in practice);
    ``inproc`` runs it in a thread of this process.
    """
    frames = max(2, total_samples // spp)
    payload = (np.arange(spp) % 1000).astype(np.complex64)
    best = None
    for _ in range(repeats):
        addr = _address(transport)
        if transport == "inproc":
            elapsed, received = (_raw if impl == "raw" else _vusrp)(addr, payload, frames)
            expected = frames * spp
        else:
            elapsed, received = _receive_from_process(impl, addr, spp, frames)
            expected = (frames - 1) * spp
        if best is None or elapsed < best[0]:
            best = (elapsed, received, expected)
        if received != expected:  # a loss is reported, never hidden by a better run
            best = (elapsed, received, expected)
            break
    elapsed, received, expected = best
    return BenchResult(transport, spp, impl, received / elapsed / 1e6, received * 8 / elapsed / 1e9,
                       expected, received)


def compare(transport: str, spp: int, total_samples: int = 1 << 24, rounds: int = 5) -> tuple[BenchResult, BenchResult]:
    """Raw and vusrp throughput, interleaved run by run (shared-machine noise hits both), best of *rounds*."""
    raw = ours = None
    for _ in range(rounds):
        r = throughput(transport, spp, total_samples, "raw", repeats=1)
        v = throughput(transport, spp, total_samples, "vusrp", repeats=1)
        raw = r if raw is None or r.msps > raw.msps else raw
        if ours is None or v.received != v.samples or (ours.received == ours.samples and v.msps > ours.msps):
            ours = v
    return raw, ours


def latency(transport: str, spp: int = 1024, trips: int = 200, impl: str = "vusrp") -> float:
    """Median one-way latency in microseconds (half a ping-pong round trip of one frame)."""
    payload = np.zeros(spp, np.complex64)
    addr_a, addr_b = _address(transport), _address(transport)
    if impl == "raw":
        ctx = zmq.Context.instance()
        a_out, a_in, b_in, b_out = (ctx.socket(zmq.DEALER) for _ in range(4))
        for s in (a_out, a_in, b_in, b_out):
            s.linger = 0
        a_out.bind(addr_a)
        b_in.connect(addr_a)
        b_out.bind(addr_b)
        a_in.connect(addr_b)

        def send_a():
            a_out.send(payload, copy=False)

        def echo_b():
            b_out.send(b_in.recv(copy=False), copy=False)

        def recv_a():
            a_in.recv(copy=False)

        sockets = (a_out, a_in, b_in, b_out)
    else:
        a_out = StreamSender(addr_a, EndpointOptions(bind=True, linger_ms=0), spp=spp)
        b_in = StreamReceiver(addr_a, EndpointOptions(bind=False, linger_ms=0))
        b_out = StreamSender(addr_b, EndpointOptions(bind=True, linger_ms=0), spp=spp)
        a_in = StreamReceiver(addr_b, EndpointOptions(bind=False, linger_ms=0))
        b_in.start()
        a_in.start()

        def send_a():
            a_out.send(payload, owned=True)

        def echo_b():
            _, samples = b_in.recv_frame(5.0)
            b_out.send(samples, owned=True)

        def recv_a():
            a_in.recv_frame(5.0)

        sockets = (a_out, a_in, b_in, b_out)
    stop = threading.Event()

    def echo_loop():
        for _ in range(trips + 10):
            if stop.is_set():
                return
            echo_b()

    thread = threading.Thread(target=echo_loop)
    thread.start()
    times = []
    for i in range(trips + 10):
        t0 = time.perf_counter()
        send_a()
        recv_a()
        if i >= 10:
            times.append((time.perf_counter() - t0) / 2)
    thread.join()
    for s in sockets:
        s.close(0)
    return statistics.median(times) * 1e6


def run_suite(transports=TRANSPORTS, sizes=(1024, 16384, 65536), total_samples: int = 1 << 24) -> list[dict]:
    """Every transport x size: raw and vusrp throughput, their ratio, and latencies."""
    rows = []
    for transport in transports:
        for spp in sizes:
            raw, ours = compare(transport, spp, total_samples)
            rows.append({
                "transport": transport, "spp": spp, "frame_bytes": HEADER_SIZE + 8 * spp,
                "raw_msps": raw.msps, "vusrp_msps": ours.msps, "ratio": ours.msps / raw.msps,
                "lossless": ours.received == ours.samples,
            })
        rows.append({"transport": transport, "spp": 1024, "latency_raw_us": latency(transport, impl="raw"),
                     "latency_vusrp_us": latency(transport, impl="vusrp")})
    return rows
