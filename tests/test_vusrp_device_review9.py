"""Review 9 of the virtual USRP: TX tuning signs, ``type=gr`` requests and restarts, late TX
bursts and tcp ports. Each test failed before its fix (the old behaviour is in its docstring)."""

from __future__ import annotations

import itertools
import threading

import numpy as np
import pytest
import zmq

import vusrp
from vusrp import (ConfigError, RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec,
                   TuneRequest, TuneRequestPolicy, TXAsyncMetadata, TXMetadata, TXMetadataEventCode)
from vusrp.endpoint import EndpointOptions
from vusrp.gr import GrSource

RATE_HZ = 1e6
IDEAL = "noise_dbfs=off"
_IDS = itertools.count()


def _inproc(name: str) -> str:
    return f"inproc://review9-{name}-{next(_IDS)}"


def _zmq_pair(addr: str, extra_rx: str = "", extra_tx: str = ""):
    """An RX and a TX device on *addr* (lockstep, 1 MS/s, no noise) and their started streams."""
    rx = vusrp.open(f"type=zmq,addr={addr},rate={RATE_HZ},{IDEAL}{extra_rx}")
    tx = vusrp.open(f"type=zmq,addr={addr},rate={RATE_HZ}{extra_tx}")
    rs, ts = rx.get_rx_stream(StreamArgs("fc32")), tx.get_tx_stream(StreamArgs("fc32"))
    rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    return rx, tx, rs, ts


def _events(ts) -> list[tuple[TXMetadataEventCode, int]]:
    """Every queued TX async event as (code, tick)."""
    out, md = [], TXAsyncMetadata()
    while ts.recv_async_msg(md, 0.0):
        out.append((md.event_code, md.time_spec.to_ticks(RATE_HZ)))
    return out


# --- 1. TX tuning: UHD's DSP sign -------------------------------------------------------------

def test_tx_auto_dsp_frequency_has_the_opposite_sign_of_rx():
    """UHD's tune helper: dsp = (rf - target) * xx_sign, -1 for TX. With lo_off=+1 MHz the TX DSP
    is -1 MHz (it was +1 MHz, the RX's sign) and both chains still sit on the target."""
    with vusrp.open(f"type=zmq,addr={_inproc('tune')}") as dev:
        tx = dev.set_tx_freq(TuneRequest(3.4e9, 1e6))
        assert (tx.actual_rf_freq, tx.actual_dsp_freq, tx.target_dsp_freq) == (3.401e9, -1e6, -1e6)
        assert dev.get_tx_freq() == 3.4e9
        rx = dev.set_rx_freq(TuneRequest(3.4e9, 1e6))
        assert (rx.actual_rf_freq, rx.actual_dsp_freq) == (3.401e9, 1e6)
        assert dev.get_rx_freq() == 3.4e9
        assert np.signbit(dev.set_tx_freq(3.4e9).actual_dsp_freq) == np.False_  # LO on target: +0.0, not -0.0


def test_tx_manual_dsp_frequency_adds_to_the_lo():
    """UHD derives the TX frequency as rf - dsp * (-1): rf 3.401e9 with dsp -1e6 is 3.400e9 (it
    was 3.402e9, the RX formula); the same request on RX gives rf - dsp = 3.402e9."""
    request = TuneRequest(3.4e9, rf_freq=3.401e9, rf_freq_policy=TuneRequestPolicy.manual, dsp_freq=-1e6,
                          dsp_freq_policy=TuneRequestPolicy.manual)
    with vusrp.open(f"type=zmq,addr={_inproc('manual')}") as dev:
        assert dev.set_tx_freq(request).actual_dsp_freq == -1e6
        assert dev.get_tx_freq() == 3.4e9
        dev.set_rx_freq(request)
        assert dev.get_rx_freq() == 3.402e9


@pytest.mark.parametrize("tx_request", [
    TuneRequest(3.4e9, 1e6),  # auto DSP with an LO offset
    TuneRequest(3.4e9, rf_freq=3.401e9, rf_freq_policy=TuneRequestPolicy.manual, dsp_freq=-1e6,
                dsp_freq_policy=TuneRequestPolicy.manual),  # what UHD's auto policy would set, by hand
], ids=["lo_off", "manual"])
def test_tx_and_rx_tuned_to_one_target_have_no_carrier_offset(tx_request):
    """End to end: a TX and an RX tuned to 3.4 GHz through LO offsets hear a DC carrier as DC.
    The manual TX was 2 MHz off (rf + |dsp|) and its carrier fell outside the 1 MS/s band."""
    rx, tx, rs, ts = _zmq_pair(_inproc("e2e"))
    try:
        tx.set_tx_freq(tx_request)
        rx.set_rx_freq(TuneRequest(3.4e9, 1e6))
        x = np.full(4096, 0.5, np.complex64)
        assert ts.send(x, TXMetadata(start_of_burst=True, end_of_burst=True), 5.0) == x.size
        buf, md = np.zeros(8192, np.complex64), RXMetadata()
        n = rs.recv(buf, md, 5.0)
        assert n == x.size and md.error_code == RXMetadataErrorCode.none
        np.testing.assert_allclose(buf[:n], 0.5, atol=1e-6)  # no rotation: 0 Hz offset
    finally:
        rx.close()
        tx.close()


# --- 2. type=gr req: at most max_samps items asked for ----------------------------------------

def test_gr_req_asks_for_at_most_max_samps_items(free_port):
    """A req source asked for 8192 items whatever max_samps; the reply then exceeded
    ZMQ_MAXMSGSIZE, libzmq dropped the connection and every recv timed out, uncounted."""
    addr = f"tcp://127.0.0.1:{free_port}"
    tx = vusrp.open(f"type=gr,addr={addr},pattern=rep,rate={RATE_HZ}")
    rx = vusrp.open(f"type=gr,addr={addr},pattern=req,rate={RATE_HZ},{IDEAL},max_samps=1000")
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        assert rs.source._request_items == 1000
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        x = (np.arange(5000) * 2.0**-16).astype(np.complex64)
        sent: list[int] = []
        thread = threading.Thread(target=lambda: sent.append(ts.send(x, TXMetadata(), 5.0)), daemon=True)
        thread.start()
        buf, md, got = np.zeros(x.size, np.complex64), RXMetadata(), 0
        while got < x.size:
            n = rs.recv(buf[got:], md, 5.0)
            assert n and md.error_code == RXMetadataErrorCode.none
            got += n
        thread.join(10)
        assert sent == [x.size] and rs.source.stats.bad_frames == 0
        np.testing.assert_array_equal(buf, x)
    finally:
        rx.close()
        tx.close()


def _rep_peer(addr: str, script, context: zmq.Context) -> tuple[threading.Thread, list[int]]:
    """A raw REP socket bound at *addr* in a thread: for each reply in *script*, take a request
    (its item count is recorded) and answer with that reply (None: close without answering)."""
    rep = context.socket(zmq.REP)
    rep.linger = 0
    rep.rcvtimeo = 5000
    rep.bind(addr)
    requests: list[int] = []

    def run() -> None:
        try:
            for reply in script:
                requests.append(int.from_bytes(rep.recv(), "little", signed=True))
                if reply is None:
                    return
                rep.send(reply)
        finally:
            rep.close(0)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, requests


def _req_source(addr: str, max_samps: int) -> GrSource:
    """A connecting req source asking for *max_samps* items (said outright: the old default was 8192)."""
    return GrSource(addr, "req", EndpointOptions(bind=False, max_samps=max_samps), rate_hz=lambda: RATE_HZ,
                    center_freq_hz=lambda: 3.4e9, request_items=max_samps)


def test_gr_req_counts_an_oversized_reply_as_a_bad_frame_and_asks_again(free_port):
    """A replier that answers with more than was asked: libzmq drops that connection for good (a
    protocol error); the source counts a bad frame, connects again and asks again (before, the
    stream stopped there silently)."""
    addr = f"tcp://127.0.0.1:{free_port}"
    context = zmq.Context()
    try:
        second = (np.arange(500) * 2.0**-16).astype(np.complex64)
        thread, requests = _rep_peer(addr, [np.zeros(2000, np.complex64), second], context)
        source = _req_source(addr, 1000)
        try:
            frame = source.recv_frame(5.0)
            assert frame is not None
            _, samples = frame
            np.testing.assert_array_equal(samples, second)
            assert requests == [1000, 1000]
            assert source.stats.bad_frames == 1 and "max_samps=1000" in source.stats.last_error
        finally:
            source.close()
        thread.join(10)
    finally:
        context.term()


def test_gr_req_asks_a_new_replier_again_when_the_first_goes_with_the_request(free_port):
    """A replier that goes after taking the request: the next one to bind the address is asked
    (a strict REQ waited for ever for the lost reply); it is not counted as a bad frame."""
    addr = f"tcp://127.0.0.1:{free_port}"
    source = _req_source(addr, 1000)
    try:
        first = zmq.Context()
        thread, requests = _rep_peer(addr, [None], first)
        assert source.recv_frame(0.2) is None  # asked; no answer
        thread.join(10)
        first.term()  # the first replier has gone, its port released
        assert requests == [1000]
        second = zmq.Context()
        try:
            x = np.ones(300, np.complex64)
            thread, requests = _rep_peer(addr, [x], second)
            frame = source.recv_frame(5.0)
            assert frame is not None and frame[1].size == 300
            assert requests == [1000] and source.stats.bad_frames == 0
            thread.join(10)
        finally:
            second.term()
    finally:
        source.close()


# --- 3. type=gr sub restart: the items dropped while stopped count in the time ---------------

def test_gr_sub_restart_counts_the_items_dropped_while_stopped():
    """After stop/start the time was the items *received* (4096) although 8192 more had been
    dropped while stopped: the first sample, TX index 12288, was stamped 4096."""
    addr = _inproc("grsub")  # inproc: what was sent has queued when the restart drops it
    tx = vusrp.open(f"type=gr,addr={addr},pattern=pub,rate={RATE_HZ}")
    rx = vusrp.open(f"type=gr,addr={addr},pattern=sub,rate={RATE_HZ},{IDEAL}")
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))

        def ramp(first: int, count: int) -> np.ndarray:  # sample k is k / 2**16, exact in float32
            return (np.arange(first, first + count) * 2.0**-16).astype(np.complex64)

        buf, md = np.zeros(4096, np.complex64), RXMetadata()
        assert ts.send(ramp(0, 4096), TXMetadata(), 5.0) == 4096
        got = 0
        while got < 4096:
            got += rs.recv(buf[got:], md, 5.0)
        rs.issue_stream_cmd(StreamCMD(StreamMode.stop_cont))
        assert ts.send(ramp(4096, 8192), TXMetadata(), 5.0) == 8192
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))  # drops the 8192 queued
        assert ts.send(ramp(12288, 2048), TXMetadata(), 5.0) == 2048
        n = rs.recv(buf[:2048], md, 5.0)
        assert n == 2048 and buf[0] == 12288 * 2.0**-16
        assert md.time_spec.to_ticks(RATE_HZ) == 12288
        assert rx.get_time_now().to_ticks(RATE_HZ) == 12288 + 2048
    finally:
        rx.close()
        tx.close()


# --- 4. a TX burst timed in the past is dropped, reported as time_error ----------------------

def test_a_tx_burst_timed_in_the_past_is_dropped_and_reported_as_time_error():
    """A burst timed at 0.5 ms when the stream is at 1 ms went out back in time (the RX logged
    "time went back 500 samples"); UHD drops it and reports EVENT_CODE_TIME_ERROR, and send
    returns every sample. An on-time burst after it goes out as usual."""
    rx, tx, rs, ts = _zmq_pair(_inproc("late"))
    try:
        burst = TXMetadata(start_of_burst=True, end_of_burst=True)
        assert ts.send(np.ones(1000, np.complex64), burst, 5.0) == 1000
        late = TXMetadata(has_time_spec=True, time_spec=TimeSpec(0.0005), start_of_burst=True, end_of_burst=True)
        assert ts.send(np.full(500, 0.5, np.complex64), late, 5.0) == 500
        on_time = TXMetadata(has_time_spec=True, time_spec=TimeSpec(0.002), start_of_burst=True, end_of_burst=True)
        assert ts.send(np.full(300, 0.25, np.complex64), on_time, 5.0) == 300
        assert _events(ts) == [(TXMetadataEventCode.burst_ack, 1000), (TXMetadataEventCode.time_error, 1000),
                               (TXMetadataEventCode.burst_ack, 2300)]
        assert (ts.late_bursts, ts.late_samples) == (1, 500)
        buf, md = np.zeros(5000, np.complex64), RXMetadata()
        assert rs.recv(buf, md, 5.0) == 1000 and md.time_spec.to_ticks(RATE_HZ) == 0
        n = rs.recv(buf, md, 5.0)  # the pause before the on-time burst, as the noise floor, then the burst
        assert n == 1300 and md.time_spec.to_ticks(RATE_HZ) == 1000 and not md.out_of_sequence
        assert np.all(buf[:1000] == 0) and np.all(buf[1000:n] == 0.25)  # the late 0.5s never heard
    finally:
        rx.close()
        tx.close()


def test_the_rest_of_a_late_burst_is_dropped_up_to_its_end_of_burst():
    """UHD's next_burst policy: once the start of a burst is late, its untimed continuation goes
    too, one time_error in all; the next burst (untimed) goes on at the stream's time."""
    rx, tx, rs, ts = _zmq_pair(_inproc("lateburst"))
    try:
        assert ts.send(np.ones(1000, np.complex64), TXMetadata(start_of_burst=True, end_of_burst=True), 5.0) == 1000
        x = np.full(200, 0.5, np.complex64)
        assert ts.send(x, TXMetadata(has_time_spec=True, time_spec=TimeSpec(0.0), start_of_burst=True), 5.0) == 200
        assert ts.send(x, TXMetadata(), 5.0) == 200
        assert ts.send(x, TXMetadata(end_of_burst=True), 5.0) == 200
        assert ts.send(np.full(100, 0.25, np.complex64), TXMetadata(start_of_burst=True, end_of_burst=True),
                       5.0) == 100
        assert [code for code, _ in _events(ts)] == [TXMetadataEventCode.burst_ack, TXMetadataEventCode.time_error,
                                                     TXMetadataEventCode.burst_ack]
        assert (ts.late_bursts, ts.late_samples) == (1, 600)
        buf, md = np.zeros(5000, np.complex64), RXMetadata()
        assert rs.recv(buf, md, 5.0) == 1000
        n = rs.recv(buf, md, 5.0)
        assert n == 100 and md.time_spec.to_ticks(RATE_HZ) == 1000 and np.all(buf[:n] == 0.25)
    finally:
        rx.close()
        tx.close()


def test_a_burst_timed_before_the_set_device_time_is_late():
    """After set_time_now(5 s) a burst timed at 1 s is in the device's past: dropped as late (it
    went out at 1 s); one at 5 s is on time."""
    rx, tx, rs, ts = _zmq_pair(_inproc("lateset"))
    try:
        tx.set_time_now(TimeSpec(5.0))
        x = np.full(100, 0.5, np.complex64)
        md = TXMetadata(has_time_spec=True, time_spec=TimeSpec(1.0), start_of_burst=True, end_of_burst=True)
        assert ts.send(x, md, 5.0) == 100
        assert _events(ts) == [(TXMetadataEventCode.time_error, 5_000_000)] and ts.late_samples == 100
        md.time_spec = TimeSpec(5.0)
        assert ts.send(x, md, 5.0) == 100
        buf, rmd = np.zeros(1000, np.complex64), RXMetadata()
        assert rs.recv(buf, rmd, 5.0) == 100 and rmd.time_spec.to_ticks(RATE_HZ) == 5_000_000
    finally:
        rx.close()
        tx.close()


# --- 5. tcp ports ------------------------------------------------------------------------------

@pytest.mark.parametrize("args", [
    "type=zmq,addr=tcp://127.0.0.1:99999",  # libzmq bound port 99999 % 65536 = 34463
    "type=zmq,addr=tcp://127.0.0.1:0",
    "type=zmq,addr=tcp://[::1]:65536",
    "type=zmq,rx_addr=tcp://127.0.0.1:5555x,tx_addr=tcp://127.0.0.1:5556",  # a connect (RX) address
    "type=gr,pattern=pull,addr=tcp://127.0.0.1:70000",
])
def test_a_tcp_port_outside_1_to_65535_is_refused_naming_the_address(args):
    bad = args.split("addr=")[1].split(",")[0]
    with pytest.raises(ConfigError, match=f"address '{bad}'".replace("[", r"\[").replace("]", r"\]")):
        vusrp.open(args)


def test_check_tcp_port_passes_valid_addresses_and_refuses_bad_binds():
    from vusrp.endpoint import StreamSender
    from vusrp.security import check_bind_address, check_tcp_port

    for addr in ("tcp://127.0.0.1:1", "tcp://127.0.0.1:65535", "tcp://[::1]:5555", "tcp://127.0.0.1:*",
                 "tcp://127.0.0.1:5555;127.0.0.1:6666", "ipc:///tmp/x", "inproc://x"):
        check_tcp_port(addr)
    with pytest.raises(ConfigError, match="tcp://127.0.0.1:99999"):
        check_bind_address("tcp://127.0.0.1:99999")
    with pytest.raises(ConfigError, match="port '0'"):
        check_tcp_port("tcp://127.0.0.1:0;127.0.0.1:5555")  # the source part too
    with pytest.raises(ConfigError, match="99999"):
        StreamSender("tcp://127.0.0.1:99999", EndpointOptions(bind=True))


@pytest.mark.parametrize("bad", [None, 5, b"type=zmq"])
def test_open_with_args_that_are_not_a_string_or_mapping_is_a_config_error(bad):
    import vusrp
    from vusrp.errors import ConfigError as VusrpConfigError

    with pytest.raises(VusrpConfigError, match="device args must be a string or a mapping"):
        vusrp.open(bad)
