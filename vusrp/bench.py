"""Transport benchmark: vusrp endpoints against raw pyzmq moving the same bytes, same run.

``throughput(transport, spp, ...)`` streams fc32 frames of *spp* samples from a sender to a
receiver through either raw pyzmq ``DEALER`` sockets (one zero-copy part per message, no
header, no flow control, no validation: the upper bound) or vusrp's ``StreamSender`` /
``StreamReceiver`` in lockstep (header, validation, credit; frames of up to the sender's
``inline_bytes`` travel inline, as one part, larger ones in two parts, see ``docs/wire.md``). ``ipc`` and ``tcp`` run the sender
in another process, as TX and RX run in practice; ``inproc`` runs it in a thread. Every
received sample is counted, so "lossless" is checked, not assumed.

Two figures per run: wall-clock MS/s, and MS per CPU-second (samples over the CPU time of
both ends, their ZeroMQ I/O threads included). On a shared machine the second is the stable
one: waiting for a core costs wall time, not CPU time. ``compare`` interleaves raw and vusrp
run by run so both meet the same load. ``latency`` times one frame's trip, ping-pong style.

The vusrp receiver here grants a credit window of ``BENCH_WINDOW`` samples: lockstep
throughput is bounded by window / (credit loop latency), and on a loaded 2-core machine
that loop takes tens of milliseconds, so the default window (2**22) would measure the
scheduler. Transfers are several windows long, so flow control is exercised throughout.
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import statistics
import tempfile
import threading
import time
from dataclasses import asdict, dataclass

import numpy as np
import zmq

from .endpoint import DEFAULT_MAX_SAMPS, EndpointOptions, StreamReceiver, StreamSender
from .errors import ConfigError
from .security import remove_ipc_file
from .wire import HEADER_SIZE

__all__ = ["BenchResult", "throughput", "compare", "latency", "check_suite", "run_suite", "TRANSPORTS", "BENCH_WINDOW"]

TRANSPORTS = ("inproc", "ipc", "tcp")
BENCH_WINDOW = 1 << 23  # samples in flight at most (64 MiB of fc32)
_counter = itertools.count()


@dataclass
class BenchResult:
    """One measurement (or the best of several)."""

    transport: str
    spp: int
    impl: str  # "raw" or "vusrp"
    msps: float  # million fc32 samples per wall-clock second
    msps_per_cpu_s: float  # million samples per CPU-second of both ends
    wall_s: float
    cpu_s: float
    samples: int  # expected
    received: int

    @property
    def lossless(self) -> bool:
        return self.received == self.samples

    def to_dict(self) -> dict:
        return asdict(self)


def _address(transport: str) -> str:
    n = next(_counter)
    if transport == "inproc":
        return f"inproc://vusrp-bench-{os.getpid()}-{n}"
    if transport == "ipc":
        return f"ipc://{tempfile.gettempdir()}/vusrp-bench-{os.getpid()}-{n}.sock"
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def _payload(spp: int) -> np.ndarray:
    return (np.arange(spp) % 1000).astype(np.complex64)


def _window(spp: int) -> int:
    return max(BENCH_WINDOW, 16 * spp)


# ---- inproc: both ends in this process --------------------------------------------------------------
def _raw_threads(addr: str, spp: int, frames: int) -> tuple[float, float, int]:
    payload = _payload(spp)
    ctx = zmq.Context.instance()
    tx, rx = ctx.socket(zmq.DEALER), ctx.socket(zmq.DEALER)
    for s in (tx, rx):
        s.linger = 0
    tx.bind(addr)
    rx.connect(addr)
    tx.send(b"x")  # connection set-up is not timed
    rx.recv()

    def send():
        for _ in range(frames):
            tx.send(payload, copy=False)

    cpu0, start = time.process_time(), time.perf_counter()
    thread = threading.Thread(target=send)
    thread.start()
    received = 0
    for _ in range(frames):
        received += len(rx.recv(copy=False).buffer) // 8
    thread.join()
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
    tx.close()
    rx.close()
    return wall, cpu, received


def _vusrp_threads(addr: str, spp: int, frames: int) -> tuple[float, float, int]:
    payload = _payload(spp)
    ctx = zmq.Context.instance()
    sender = StreamSender(addr, EndpointOptions(bind=True, linger_ms=0), rate_hz=1e6, spp=spp, context=ctx)
    receiver = StreamReceiver(addr, EndpointOptions(bind=False, linger_ms=0), window=_window(spp), context=ctx)
    receiver.start()
    sender.wait_credit(5.0)

    def send():
        for i in range(frames):
            sender.send(payload, owned=True, timeout_s=30.0, eob=i == frames - 1)

    cpu0, start = time.process_time(), time.perf_counter()
    thread = threading.Thread(target=send)
    thread.start()
    received = 0
    while received < frames * spp:
        got = receiver.recv_frame(10.0)
        if got is None:
            break
        received += got[1].shape[0]
        del got  # dropped before the next receive, as the raw loop drops its frame
    thread.join()
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
    sender.close(0)
    receiver.close(0)
    return wall, cpu, received


# ---- ipc/tcp: the sender in another process ----------------------------------------------------------
def _sender_main(impl: str, addr: str, spp: int, frames: int, report) -> None:
    """The sending process: raw DEALER or a vusrp StreamSender binding *addr*; reports its CPU time."""
    payload = _payload(spp)
    ctx = zmq.Context()
    if impl == "raw":
        sock = ctx.socket(zmq.DEALER)
        sock.linger = 5000
        sock.bind(addr)
        sock.recv()  # the receiver says hello: start
        cpu0 = time.process_time()
        for _ in range(frames):
            sock.send(payload, copy=False)
        sock.recv()  # the receiver has everything
        cpu = time.process_time() - cpu0
        sock.close()
    else:
        sender = StreamSender(addr, EndpointOptions(bind=True, linger_ms=5000), rate_hz=1e6, spp=spp, context=ctx)
        sender.wait_credit(30.0)
        cpu0 = time.process_time()
        for i in range(frames):
            sender.send(payload, owned=True, timeout_s=30.0, eob=i == frames - 1)
        sender.wait_acknowledged(30.0)  # the receiver has everything
        cpu = time.process_time() - cpu0
        sender.close()
    ctx.term()
    report.send(cpu)
    report.close()


def _from_process(impl: str, addr: str, spp: int, frames: int) -> tuple[float, float, int]:
    mp = multiprocessing.get_context("spawn")
    parent_end, child_end = mp.Pipe(duplex=False)
    proc = mp.Process(target=_sender_main, args=(impl, addr, spp, frames, child_end))
    proc.start()
    child_end.close()
    ctx = zmq.Context()
    received = 0
    wall = cpu = 0.0
    try:
        if impl == "raw":
            sock = ctx.socket(zmq.DEALER)
            sock.linger = 1000
            sock.connect(addr)
            sock.send(b"go")
            sock.recv(copy=False)  # the first frame starts the clocks (process start-up is not timed)
            cpu0, start = time.process_time(), time.perf_counter()
            for _ in range(frames - 1):
                received += len(sock.recv(copy=False).buffer) // 8
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
            sock.send(b"done")
            sock.close()
        else:
            receiver = StreamReceiver(addr, EndpointOptions(bind=False, linger_ms=1000), window=_window(spp),
                                      context=ctx)
            started = receiver.recv_frame(60.0) is not None  # starts the clocks (start-up is not timed)
            cpu0, start = time.process_time(), time.perf_counter()
            while started and received < (frames - 1) * spp:
                got = receiver.recv_frame(10.0)
                if got is None:
                    break
                received += got[1].shape[0]
                del got  # dropped before the next receive, as the raw loop drops its frame
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
            receiver.close()  # after the EOB acknowledgement went out
        child_cpu = parent_end.recv() if parent_end.poll(60) else float("nan")
    finally:
        proc.join(60)
        if proc.is_alive():
            proc.kill()
            proc.join()
        ctx.term()
    # the child's CPU time covers the first frame too: a slight overcount, against the result
    return wall, cpu + child_cpu, received


def throughput(transport: str, spp: int, total_samples: int = 1 << 25, impl: str = "vusrp",
               repeats: int = 3) -> BenchResult:
    """Best of *repeats* runs moving *total_samples* fc32 samples in frames of *spp*."""
    if transport not in TRANSPORTS:
        raise ConfigError(f"throughput: transport {transport!r} must be one of {TRANSPORTS}")
    frames = max(2, total_samples // spp)
    best: BenchResult | None = None
    for _ in range(repeats):
        expected = frames * spp
        addr = _address(transport)
        if transport == "inproc":
            wall, cpu, received = (_raw_threads if impl == "raw" else _vusrp_threads)(addr, spp, frames)
        else:
            wall, cpu, received = _from_process(impl, addr, spp, frames)
            expected = (frames - 1) * spp  # the first frame only starts the clocks
            remove_ipc_file(addr)  # raw pyzmq leaves the binder's socket file behind
        result = BenchResult(transport, spp, impl, received / wall / 1e6, received / cpu / 1e6 if cpu else 0.0,
                             wall, cpu, expected, received)
        if not result.lossless:
            return result  # a loss is reported, never hidden by a better run
        if best is None or result.msps > best.msps:
            best = result
    return best


def _best(results: list[BenchResult]) -> BenchResult:
    """The best wall-clock and the best per-CPU figure (each over the runs), a loss always shown."""
    lossy = [r for r in results if not r.lossless]
    if lossy:
        return lossy[0]
    fastest = max(results, key=lambda r: r.msps)
    leanest = max(results, key=lambda r: r.msps_per_cpu_s)
    return BenchResult(fastest.transport, fastest.spp, fastest.impl, fastest.msps, leanest.msps_per_cpu_s,
                       fastest.wall_s, leanest.cpu_s, fastest.samples, fastest.received)


def compare(transport: str, spp: int, total_samples: int = 1 << 25, rounds: int = 5) -> tuple[BenchResult, BenchResult]:
    """Raw and vusrp, interleaved run by run (shared-machine noise hits both), best of *rounds*."""
    raws, ours = [], []
    for _ in range(rounds):
        raws.append(throughput(transport, spp, total_samples, "raw", repeats=1))
        ours.append(throughput(transport, spp, total_samples, "vusrp", repeats=1))
    return _best(raws), _best(ours)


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
    for addr in (addr_a, addr_b):
        remove_ipc_file(addr)
    return statistics.median(times) * 1e6


MAX_BENCH_SAMPLES = 1 << 32   # samples per timed run (32 GiB of fc32 through the transport)
MAX_BENCH_ROUNDS = 100


def check_suite(transports, sizes, total_samples: int, rounds: int) -> None:
    """Refuse what ``run_suite`` cannot measure, naming the argument (the command line's checks).

    Raises
    ------
    ConfigError
        An unknown transport, no transport or size at all, a frame size outside
        [1, ``DEFAULT_MAX_SAMPS``], fewer than one sample per run, fewer than one round.
    """
    if not transports:
        raise ConfigError("--transports: name at least one of " + ", ".join(TRANSPORTS))
    for transport in transports:
        if transport not in TRANSPORTS:
            raise ConfigError(f"--transports: {transport!r} is not one of {', '.join(TRANSPORTS)}")
    if not sizes:
        raise ConfigError("--sizes: give at least one frame size (samples per frame)")
    for spp in sizes:
        if not 1 <= spp <= DEFAULT_MAX_SAMPS:
            raise ConfigError(f"--sizes: {spp} samples per frame must be within [1, {DEFAULT_MAX_SAMPS}]")
    # upper bounds: 1e20 samples or rounds had run for ever
    if not 1 <= total_samples <= MAX_BENCH_SAMPLES:
        raise ConfigError(f"--samples={total_samples} must be within [1, {MAX_BENCH_SAMPLES}]")
    if not 1 <= rounds <= MAX_BENCH_ROUNDS:
        raise ConfigError(f"--rounds={rounds} must be within [1, {MAX_BENCH_ROUNDS}]")


def run_suite(transports=TRANSPORTS, sizes=(1024, 16384, 65536, 262144), total_samples: int = 1 << 25,
              rounds: int = 5) -> list[dict]:
    """Every transport x size: raw and vusrp throughput (wall and per CPU-second), ratios, latencies.

    Raises
    ------
    ConfigError
        For arguments it cannot measure (see ``check_suite``).
    """
    check_suite(tuple(transports), tuple(sizes), total_samples, rounds)
    rows = []
    for transport in transports:
        for spp in sizes:
            raw, ours = compare(transport, spp, total_samples, rounds)
            rows.append({
                "transport": transport, "spp": spp, "frame_bytes": HEADER_SIZE + 8 * spp,
                "raw_msps": raw.msps, "vusrp_msps": ours.msps, "ratio": ours.msps / raw.msps,
                "raw_msps_per_cpu_s": raw.msps_per_cpu_s, "vusrp_msps_per_cpu_s": ours.msps_per_cpu_s,
                "cpu_ratio": ours.msps_per_cpu_s / raw.msps_per_cpu_s if raw.msps_per_cpu_s else float("nan"),
                "lossless": ours.lossless and raw.lossless, "load_average_1min": os.getloadavg()[0],
            })
        rows.append({"transport": transport, "spp": 1024, "latency_raw_us": latency(transport, impl="raw"),
                     "latency_vusrp_us": latency(transport, impl="vusrp")})
    return rows
