"""Security of the GNU Radio-style sockets and of ``foxhunt rx --pub``.

``type=gr`` over CURVE: a bound socket with keys could not be opened (the authenticator was
stored as an attribute of the pyzmq socket, which pyzmq reads as a socket option, and the
authenticator it had started kept the context from terminating: a hang). ``--pub``: the PUB
socket had no bound on what its subscribers send."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import vusrp
from vusrp import RXMetadata, StreamArgs, StreamCMD, StreamMode, TXMetadata
from vusrp.security import create_keys

__all__: list[str] = []


@pytest.mark.timeout(60)
def test_a_bound_gr_push_streams_over_curve_to_a_pull(tmp_path, free_port):
    keys = create_keys(tmp_path / "keys")
    addr = f"tcp://127.0.0.1:{free_port}"
    tx = vusrp.open(f"type=gr,addr={addr},pattern=push,bind=1,curve={keys}")
    rx = vusrp.open(f"type=gr,addr={addr},pattern=pull,bind=0,curve={keys},noise_dbfs=off")
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        x = np.full(1000, 0.25 - 0.5j, np.complex64)
        assert ts.send(x, TXMetadata(start_of_burst=True, end_of_burst=True), 5.0) == 1000
        buf, md = np.zeros(1000, np.complex64), RXMetadata()
        got = 0
        while got < 1000:
            n = rs.recv(buf[got:], md, 5.0)
            assert n > 0, md.strerror()
            got += n
        np.testing.assert_array_equal(buf, x)
    finally:
        tx.close()
        rx.close()
    assert not [t for t in threading.enumerate() if "Authenticator" in type(t).__name__]


@pytest.mark.timeout(60)
def test_a_gr_socket_that_fails_to_bind_stops_its_authenticator(tmp_path, free_port):
    """A bind refused after the authenticator started (a wildcard address here) must not leave
    it running: the device's context would never terminate."""
    keys = create_keys(tmp_path / "keys")
    dev = vusrp.open(f"type=gr,addr=tcp://0.0.0.0:{free_port},pattern=push,bind=1,curve={keys}")
    before = threading.active_count()
    try:
        with pytest.raises(vusrp.VusrpError, match="wildcard|0.0.0.0"):
            dev.get_tx_stream(StreamArgs("fc32"))
        assert threading.active_count() == before
    finally:
        dev.close()


def test_rx_pub_socket_bounds_what_subscribers_send(free_port):
    """``foxhunt rx --pub`` reads its subscribers' subscription messages: bounded like every
    receiving socket (unbounded, one 32 MiB subscription cost the publisher 1.5 GiB)."""
    from types import SimpleNamespace

    import zmq

    from search.radio_cli import PUB_MAX_SUBSCRIPTION_BYTES, _Outputs

    out = _Outputs(SimpleNamespace(json=True, pub=f"tcp://127.0.0.1:{free_port}", log=None))
    try:
        assert out._pub.getsockopt(zmq.MAXMSGSIZE) == PUB_MAX_SUBSCRIPTION_BYTES == 4096
    finally:
        out.close()
