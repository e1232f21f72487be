"""``type=gr`` against Debian's real GNU Radio (every gr-zeromq pattern) and against bare pyzmq peers (bind=0|1)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import textwrap
import threading

import numpy as np
import pytest
import zmq

import vusrp
from tests.peers import GR_PYTHON, need_gnuradio
from vusrp import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TXMetadata

N = 60_000  # items per pattern
SCALE = 2.0**-16  # item i is (i - i j) / 65536: exact in float32 and inside the RX's full scale
DATA = ((np.arange(N) - 1j * np.arange(N)) * SCALE).astype(np.complex64)
IDEAL_RX = "noise_dbfs=off"  # the virtual RX adds no noise: bit-exact comparisons


def _ports(count: int) -> list[int]:
    sockets = [socket.socket() for _ in range(count)]
    try:
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]
    finally:
        for s in sockets:
            s.close()


class _GnuRadio:
    """A GNU Radio flowgraph in Debian's python, started, told when to stop through stdin."""

    def __init__(self, script: str, *args: str) -> None:
        need_gnuradio()
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        self.proc = subprocess.Popen([GR_PYTHON, "-c", textwrap.dedent(script), *args], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        line = self.proc.stdout.readline()
        if line.strip() != "started":
            self.proc.kill()
            raise AssertionError(f"GNU Radio did not start: {line!r} {self.proc.stderr.read()[-2000:]}")

    def finish(self, timeout: float = 60.0) -> str:
        out, err = self.proc.communicate("stop\n", timeout=timeout)
        assert self.proc.returncode == 0, err[-2000:]
        return out

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


_GR_SINKS = """
    import sys
    from gnuradio import gr, blocks, zeromq
    n = int(sys.argv[1])
    push, pub, rep = (f"tcp://127.0.0.1:{p}" for p in sys.argv[2:5])
    data = [complex(i, -i) / 65536 for i in range(n)]
    item = gr.sizeof_gr_complex
    tb = gr.top_block()
    tb.connect(blocks.vector_source_c(data, False), zeromq.push_sink(item, 1, push, 100, False, -1))
    # PUB has no flow control and late joiners miss the start: a paced, repeating ramp
    tb.connect(blocks.vector_source_c(data, True), blocks.throttle(item, 4e5), zeromq.pub_sink(item, 1, pub, 100, False, -1))
    tb.connect(blocks.vector_source_c(data, False), zeromq.rep_sink(item, 1, rep, 100, False, -1))
    tb.start()
    print("started", flush=True)
    sys.stdin.readline()
    tb.stop()
    tb.wait()
"""


def _receive(device_args: str, count: int, timeout_s: float = 20.0) -> np.ndarray:
    dev = vusrp.open(device_args)
    try:
        rs = dev.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=count))
        out = np.zeros(count, np.complex64)
        md = RXMetadata()
        got = 0
        idle = 0.0
        while got < count and idle < timeout_s:
            n = rs.recv(out[got:], md, 0.5)
            assert md.error_code in (RXMetadataErrorCode.none, RXMetadataErrorCode.timeout), md.strerror()
            idle = 0.0 if n else idle + 0.5
            got += n
        return out[:got]
    finally:
        dev.close()


@pytest.mark.gnuradio
def test_receiving_from_gnuradio_push_pub_and_rep_sinks():
    ports = _ports(3)
    gr = _GnuRadio(_GR_SINKS, str(N), *map(str, ports))
    try:
        results: dict[str, np.ndarray] = {}

        def take(pattern: str, port: int, count: int) -> None:
            results[pattern] = _receive(f"type=gr,addr=tcp://127.0.0.1:{port},pattern={pattern},rate=2e6,{IDEAL_RX}", count)

        threads = [threading.Thread(target=take, args=(p, port, c))
                   for p, port, c in [("pull", ports[0], N), ("sub", ports[1], 40_000), ("req", ports[2], N)]]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        gr.finish()
    finally:
        gr.kill()
    np.testing.assert_array_equal(results["pull"], DATA)  # push/pull: every item, in order
    np.testing.assert_array_equal(results["req"], DATA)  # req/rep: every item, in order
    sub = results["sub"]
    assert sub.size == 40_000
    index = np.rint(sub.real / SCALE).astype(np.int64)
    np.testing.assert_array_equal(np.diff(index) % N, 1)  # pub/sub: a gapless run of the cyclic ramp
    np.testing.assert_array_equal(sub.imag, -sub.real)


_GR_SOURCES = """
    import json, sys, time
    from gnuradio import gr, blocks, zeromq
    n = int(sys.argv[1])
    ports, files = sys.argv[2:5], sys.argv[5:8]
    item = gr.sizeof_gr_complex
    tb = gr.top_block()
    heads = []
    for make, port, path in zip((zeromq.pull_source, zeromq.sub_source, zeromq.req_source), ports, files):
        head = blocks.head(item, n)
        sink = blocks.file_sink(item, path, False)
        sink.set_unbuffered(True)
        tb.connect(make(item, 1, f"tcp://127.0.0.1:{port}", 100, False, -1), head, sink)
        heads.append(head)
    tb.start()
    print("started", flush=True)
    deadline = time.monotonic() + 60
    while any(h.nitems_written(0) < n for h in heads) and time.monotonic() < deadline:
        time.sleep(0.02)
    print(json.dumps([h.nitems_written(0) for h in heads]), flush=True)
    sys.stdin.readline()
    tb.stop()
    tb.wait()
"""


def _transmit(device_args: str, samples: np.ndarray, errors: list) -> None:
    try:
        dev = vusrp.open(device_args)
        try:
            ts = dev.get_tx_stream(StreamArgs("fc32"))
            sent = 0
            for i, part in enumerate(np.array_split(samples, 7)):
                sent += ts.send(part, TXMetadata(start_of_burst=i == 0, end_of_burst=i == 6), 30.0)
            assert sent == samples.size
        finally:
            dev.close()
    except BaseException as exc:  # surfaced in the main thread
        errors.append(exc)


@pytest.mark.gnuradio
def test_transmitting_to_gnuradio_pull_sub_and_req_sources_exactly(tmp_path):
    ports = _ports(3)
    files = [tmp_path / f"{p}.cf32" for p in ("pull", "sub", "req")]
    errors: list = []
    threads = [threading.Thread(target=_transmit, args=(f"type=gr,addr=tcp://127.0.0.1:{port},pattern={p},bind=1",
                                                        DATA, errors))
               for p, port in zip(("push", "pub", "rep"), ports)]
    for t in threads:  # our sockets bind first; GNU Radio's sources connect
        t.start()
    gr = _GnuRadio(_GR_SOURCES, str(N), *map(str, ports), *map(str, files))
    try:
        counts = json.loads(gr.proc.stdout.readline())
        for t in threads:
            t.join(60)
        gr.finish()
    finally:
        gr.kill()
    assert not errors, errors
    assert counts == [N, N, N]
    for path in files:
        np.testing.assert_array_equal(np.fromfile(path, np.complex64), DATA, err_msg=path.name)


# ---- bind=0|1 both ways, against bare pyzmq peers speaking gr-zeromq's raw items ------------------------
_PEER_FOR_SOURCE = {"pull": zmq.PUSH, "sub": zmq.PUB, "req": zmq.REP}
_PEER_FOR_SINK = {"push": zmq.PULL, "pub": zmq.SUB, "rep": zmq.REQ}


def _peer(kind: int, addr: str, bind: bool) -> zmq.Socket:
    sock = zmq.Context.instance().socket(kind)
    sock.linger = 0
    sock.rcvtimeo = 10_000
    sock.sndtimeo = 10_000
    if kind == zmq.SUB:
        sock.setsockopt(zmq.SUBSCRIBE, b"")
    (sock.bind if bind else sock.connect)(addr)
    return sock


@pytest.mark.parametrize("bind", [0, 1])
@pytest.mark.parametrize("pattern", ["pull", "sub", "req"])
def test_gr_source_patterns_and_binds(pattern, bind, free_port):
    addr = f"tcp://127.0.0.1:{free_port}"
    peer_kind = _PEER_FOR_SOURCE[pattern]
    peer = None if bind else _peer(peer_kind, addr, bind=True)  # the side that binds comes first
    dev = vusrp.open(f"type=gr,addr={addr},pattern={pattern},bind={bind},rate=1e6,{IDEAL_RX}")
    try:
        rs = dev.get_rx_stream(StreamArgs("fc32"))
        if peer is None:
            peer = _peer(peer_kind, addr, bind=False)
        rs.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=3000))
        chunks = np.array_split(DATA[:3000], 3)
        stop = threading.Event()

        def serve() -> None:
            if peer_kind == zmq.REP:
                for chunk in chunks:
                    request = peer.recv()
                    assert int.from_bytes(request, "little") >= chunk.size
                    peer.send(chunk)
            else:
                while not stop.is_set():  # PUB: repeat until the subscription has caught on
                    for chunk in chunks:
                        peer.send(chunk)
                    if peer_kind == zmq.PUSH:
                        return
                    stop.wait(0.05)

        thread = threading.Thread(target=serve, daemon=True)
        thread.start()
        out = np.zeros(3000, np.complex64)
        md = RXMetadata()
        got = 0
        for _ in range(40):
            got += rs.recv(out[got:], md, 0.5)
            if got == 3000:
                break
        stop.set()
        thread.join(10)
        if pattern == "sub":
            index = np.rint(out.real / SCALE).astype(np.int64)
            assert got == 3000 and np.all(np.diff(index) % 3000 == 1)  # whole messages, in order, repeating
        else:
            np.testing.assert_array_equal(out[:got], DATA[:3000])
    finally:
        dev.close()
        if peer is not None:
            peer.close()


@pytest.mark.parametrize("bind", [0, 1])
@pytest.mark.parametrize("pattern", ["push", "pub", "rep"])
def test_gr_sink_patterns_and_binds(pattern, bind, free_port):
    addr = f"tcp://127.0.0.1:{free_port}"
    peer_kind = _PEER_FOR_SINK[pattern]
    peer = None if bind else _peer(peer_kind, addr, bind=True)
    dev = vusrp.open(f"type=gr,addr={addr},pattern={pattern},bind={bind},rate=1e6")
    try:
        ts = dev.get_tx_stream(StreamArgs("fc32"))
        if peer is None:
            peer = _peer(peer_kind, addr, bind=False)
        errors: list = []

        def send() -> None:
            try:
                assert ts.send(DATA[:5000], TXMetadata(), 10.0) == 5000
            except BaseException as exc:
                errors.append(exc)

        thread = threading.Thread(target=send)
        thread.start()
        received = []
        while sum(r.size for r in received) < 5000:
            if peer_kind == zmq.REQ:
                peer.send((1000).to_bytes(4, "little"))
            message = np.frombuffer(peer.recv(), np.complex64)
            assert peer_kind != zmq.REQ or message.size <= 1000  # the replier honours the request
            received.append(message)
        thread.join(10)
        assert not errors, errors
        np.testing.assert_array_equal(np.concatenate(received), DATA[:5000])  # the XPUB waited for us: no loss
    finally:
        dev.close()
        if peer is not None:
            peer.close()


def test_gr_rejects_a_wrong_pattern_and_sc16():
    dev = vusrp.open("type=gr,addr=tcp://127.0.0.1:1,pattern=dealer")
    with pytest.raises(vusrp.ConfigError, match="pattern='dealer'"):
        dev.get_rx_stream(StreamArgs("fc32"))
    with pytest.raises(vusrp.ConfigError, match="fc32"):
        vusrp.open("type=gr,addr=tcp://127.0.0.1:1").get_tx_stream(StreamArgs("sc16"))


def test_gr_source_time_stays_continuous_across_a_rate_change(free_port):
    """Raw items carry no time, so the source counts them; after ``set_rx_rate`` the items
    already received keep their duration (before, they were restamped at the new rate and the
    time went back: 1000 items at 1 MS/s, then 2 MS/s, read 0.5 ms instead of 1 ms)."""
    addr = f"tcp://127.0.0.1:{free_port}"
    peer = _peer(zmq.PUSH, addr, bind=True)
    dev = vusrp.open(f"type=gr,addr={addr},pattern=pull,bind=0,rate=1e6,{IDEAL_RX}")
    try:
        rs = dev.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        out = np.zeros(1000, np.complex64)
        md = RXMetadata()
        peer.send(DATA[:1000])
        assert rs.recv(out, md, 5.0) == 1000 and md.time_spec.get_real_secs() == 0.0
        dev.set_rx_rate(2e6)
        peer.send(DATA[1000:2000])
        peer.send(DATA[2000:3000])
        times = []
        for _ in range(2):
            assert rs.recv(out, md, 5.0) == 1000
            times.append(md.time_spec.get_real_secs())
        assert times == [pytest.approx(1e-3, abs=1e-12), pytest.approx(1.5e-3, abs=1e-12)]
    finally:
        dev.close()
        peer.close()
