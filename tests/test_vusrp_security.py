"""Security: loopback binds, refused wildcards, bounded messages, CURVE with real keys."""

from __future__ import annotations

import numpy as np
import pytest
import zmq

from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender
from vusrp.errors import SecurityError
from vusrp.security import CurveKeys, check_bind_address, create_keys, is_loopback_address, remove_ipc_file
from vusrp.wire import FrameHeader, encode_frame


@pytest.mark.parametrize("addr", ["tcp://*:5555", "tcp://0.0.0.0:5555", "tcp://[::]:5555"])
def test_wildcard_bind_is_refused_unless_asked(addr):
    with pytest.raises(SecurityError, match="allow_wildcard"):
        check_bind_address(addr)
    check_bind_address(addr, allow_wildcard=True)


def test_unknown_transports_are_refused():
    with pytest.raises(SecurityError, match="transport"):
        check_bind_address("pgm://eth0;239.192.1.1:5555")
    with pytest.raises(SecurityError, match="no transport"):
        check_bind_address("127.0.0.1:5555")


def test_loopback_detection():
    assert is_loopback_address("tcp://127.0.0.1:1")
    assert is_loopback_address("tcp://localhost:1")
    assert is_loopback_address("tcp://[::1]:1")
    assert is_loopback_address("ipc:///tmp/x")
    assert not is_loopback_address("tcp://10.0.0.1:1")


def test_a_device_refuses_to_bind_everywhere(free_port):
    import vusrp

    dev = vusrp.open(f"type=zmq,addr=tcp://*:{free_port}")
    with pytest.raises(SecurityError):
        dev.get_tx_stream(vusrp.StreamArgs("fc32"))


def test_oversized_messages_never_reach_python(free_port):
    addr = f"tcp://127.0.0.1:{free_port}"
    receiver = StreamReceiver(addr, EndpointOptions(bind=True, max_samps=1000))
    ctx = zmq.Context.instance()
    peer = ctx.socket(zmq.DEALER)
    peer.linger = 0
    peer.connect(addr)
    try:
        big = np.zeros(5000, np.complex64)
        peer.send_multipart(encode_frame(FrameHeader(num_samps=5000, rate_hz=1.0), big))
        assert receiver.recv_frame(0.5) is None  # libzmq dropped the peer (ZMQ_MAXMSGSIZE)
    finally:
        peer.close()
        receiver.close()


def test_curve_encrypts_and_rejects_an_unauthorised_client(tmp_path, free_port):
    good = create_keys(tmp_path / "keys")
    create_keys(tmp_path / "other")  # a client whose key the server has never seen
    addr = f"tcp://127.0.0.1:{free_port}"
    sender = StreamSender(addr, EndpointOptions(bind=True, curve=CurveKeys(good), linger_ms=0), rate_hz=1e6)
    rogue = StreamReceiver(addr, EndpointOptions(bind=False, curve=_mixed_keys(tmp_path), linger_ms=0))
    try:
        # the rogue's credit never arrives: the ZAP handler refuses its key
        rogue.start()
        assert sender.wait_credit(0.5) == 0
        honest = StreamReceiver(addr, EndpointOptions(bind=False, curve=CurveKeys(good), linger_ms=0))
        try:
            honest.start()
            assert sender.wait_credit(5.0) > 0
            x = (np.arange(100) * (1 + 1j)).astype(np.complex64)
            assert sender.send(x, timeout_s=5.0) == 100
            header, y = honest.recv_frame(5.0)
            np.testing.assert_array_equal(y, x)
            assert rogue.recv_frame(0.2) is None
        finally:
            honest.close()
    finally:
        rogue.close()
        sender.close()


def _mixed_keys(tmp_path):
    """A key directory with the real server's public key but an unauthorised client pair."""
    import shutil

    mixed = tmp_path / "mixed"
    mixed.mkdir()
    shutil.copy(tmp_path / "keys" / "server.key", mixed / "server.key")
    shutil.copy(tmp_path / "other" / "client.key", mixed / "client.key")
    shutil.copy(tmp_path / "other" / "client.key_secret", mixed / "client.key_secret")
    return CurveKeys(mixed)


def test_no_pickle_on_the_wire():
    """Nothing in vusrp deserialises Python objects from a socket (no pickle, no *_pyobj)."""
    import re
    from pathlib import Path

    import vusrp

    package = Path(vusrp.__file__).parent
    pattern = re.compile(r"\bpickle\b|recv_pyobj|send_pyobj|\bmarshal\b|\bshelve\b")
    offenders = [f"{path.name}:{n}" for path in sorted(package.glob("*.py"))
                 for n, line in enumerate(path.read_text().splitlines(), 1) if pattern.search(line)]
    assert offenders == []


def test_devices_stream_over_curve_and_a_device_with_the_wrong_keys_gets_nothing(tmp_path, free_port):
    import vusrp
    from vusrp import RXMetadata, StreamArgs, StreamCMD, StreamMode, TXMetadata

    keys = create_keys(tmp_path / "keys")
    create_keys(tmp_path / "other")
    addr = f"tcp://127.0.0.1:{free_port}"
    tx = vusrp.open(f"type=zmq,addr={addr},curve={keys}")
    rx = vusrp.open(f"type=zmq,addr={addr},curve={keys},noise_dbfs=off")
    rogue = vusrp.open(f"type=zmq,addr={addr},curve={_mixed_keys(tmp_path).directory},noise_dbfs=off")
    try:
        ts = tx.get_tx_stream(StreamArgs("fc32"))
        rs, rr = rx.get_rx_stream(StreamArgs("fc32")), rogue.get_rx_stream(StreamArgs("fc32"))
        for s in (rs, rr):
            s.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        x = np.full(1000, 0.25 - 0.5j, np.complex64)
        assert ts.send(x, TXMetadata(start_of_burst=True, end_of_burst=True), 5.0) == 1000
        buf, md = np.zeros(1000, np.complex64), RXMetadata()
        assert rs.recv(buf, md, 5.0) == 1000 and md.end_of_burst
        np.testing.assert_array_equal(buf, x)
        assert rr.recv(buf, md, 0.2) == 0 and md.strerror() == "ERROR_CODE_TIMEOUT"
    finally:
        for dev in (tx, rx, rogue):
            dev.close()
    with pytest.raises(SecurityError, match="does not exist"):
        vusrp.open(f"type=zmq,addr={addr},curve={tmp_path / 'nowhere'}")


# ---- ipc socket files: libzmq >= 4.2 leaves the binder's file; the endpoints remove it --------------------
def test_closing_an_ipc_endpoint_removes_its_socket_file_and_only_the_binder_does(tmp_path):
    path = tmp_path / "stream.sock"
    addr = f"ipc://{path}"
    sender = StreamSender(addr, EndpointOptions(bind=True, linger_ms=0), rate_hz=1e6, spp=256)
    receiver = StreamReceiver(addr, EndpointOptions(bind=False, linger_ms=0))
    assert path.exists()
    receiver.close(0)
    assert path.exists()  # the connecting end never removes it
    sender.close(0)
    assert not path.exists()
    # and a raw pyzmq bind does leave it (what the removal is for)
    ctx = zmq.Context.instance()
    raw = ctx.socket(zmq.DEALER)
    raw.bind(addr)
    raw.close(0)
    assert path.exists()
    assert remove_ipc_file(addr) and not path.exists()


def test_remove_ipc_file_leaves_everything_else_alone(tmp_path):
    plain = tmp_path / "not-a-socket"
    plain.write_text("keep me")
    assert not remove_ipc_file(f"ipc://{plain}")
    assert plain.read_text() == "keep me"
    assert not remove_ipc_file(f"ipc://{tmp_path / 'missing.sock'}")
    assert not remove_ipc_file("ipc://@abstract-name")
    assert not remove_ipc_file("tcp://127.0.0.1:5555")
    assert not remove_ipc_file("inproc://x")


def test_a_gnu_radio_style_sink_removes_its_ipc_file(tmp_path):
    from vusrp.gr import GrSink

    path = tmp_path / "gr.sock"
    sink = GrSink(f"ipc://{path}", "push", EndpointOptions(bind=True, linger_ms=0), rate_hz=1e6)
    assert path.exists()
    sink.close()
    assert not path.exists()
