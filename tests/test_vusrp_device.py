"""Virtual USRPs end to end: UHD semantics, both clocks, the RX front end, malformed frames."""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import pytest
import zmq

import vusrp
from vusrp import (RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TuneRequest,
                   TXAsyncMetadata, TXMetadata, TXMetadataEventCode)
from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender
from vusrp.frontend import RxFrontEnd

IDEAL = "noise_dbfs=off"  # no noise: bit-exact comparisons


def _addr(kind: str, port: int, tmp_path) -> str:
    return {"tcp": f"tcp://127.0.0.1:{port}", "ipc": f"ipc://{tmp_path}/v.sock", "inproc": f"inproc://v{port}"}[kind]


def _send_in_thread(streamer, chunks, timeout=10.0, first_time=None):
    """Send *chunks* (SOB on the first, EOB on the last) from a thread; return (thread, result list)."""
    result: list = []

    def run():
        sent = 0
        for i, chunk in enumerate(chunks):
            md = TXMetadata()
            md.start_of_burst = i == 0
            md.end_of_burst = i == len(chunks) - 1
            if i == 0 and first_time is not None:
                md.has_time_spec = True
                md.time_spec = first_time
            sent += streamer.send(chunk, md, timeout)
        result.append(sent)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, result


def _recv_all(streamer, chunk=50_000, timeout=5.0, limit=None):
    md = RXMetadata()
    buf = np.zeros(chunk, np.complex64)
    out, mds = [], []
    while True:
        n = streamer.recv(buf, md, timeout)
        mds.append((n, md.time_spec.get_real_secs(), md.error_code, md.end_of_burst, md.lost_samples))
        if n:
            out.append(buf[:n].copy())
        if md.end_of_burst or md.error_code == RXMetadataErrorCode.timeout:
            break
        if limit is not None and sum(len(o) for o in out) >= limit:
            break
    return (np.concatenate(out) if out else np.zeros(0, np.complex64)), mds


def _pair(addr, extra_rx="", extra_tx="", rng=None):
    rx = vusrp.open(f"type=zmq,addr={addr},rate=1e6,{IDEAL},{extra_rx}", rng=rng)
    tx = vusrp.open(f"type=zmq,addr={addr},rate=1e6,{extra_tx}")
    return rx, tx


@pytest.mark.parametrize("transport", ["tcp", "ipc", "inproc"])
def test_lockstep_is_lossless_and_bit_exact(transport, free_port, tmp_path, rng):
    addr = _addr(transport, free_port, tmp_path)
    rx, tx = _pair(addr, extra_rx="window=20000", extra_tx="spp=3000")
    try:
        ts = tx.get_tx_stream(StreamArgs("fc32"))
        rs = rx.get_rx_stream(StreamArgs("fc32"))
        x = (0.3 * (rng.standard_normal(250_000) + 1j * rng.standard_normal(250_000))).astype(np.complex64)
        x = np.clip(x.view(np.float32), -1, 1).view(np.complex64)
        thread, sent = _send_in_thread(ts, np.array_split(x, 7))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        y, mds = _recv_all(rs, chunk=33_333)
        thread.join(10)
        assert sent == [x.size]
        np.testing.assert_array_equal(y, x)
        assert mds[-1][3]  # end of burst
        assert all(m[2] == RXMetadataErrorCode.none for m in mds)
        # every recv's time_spec is the sample count so far / rate
        starts = np.cumsum([0] + [m[0] for m in mds[:-1]])
        np.testing.assert_allclose([m[1] for m in mds], starts / 1e6)
        assert rx.get_time_now().get_real_secs() == pytest.approx(x.size / 1e6)
    finally:
        rx.close()
        tx.close()


def test_lockstep_is_deterministic_whatever_the_chunking(free_port, tmp_path):
    x = np.exp(2j * np.pi * 0.01 * np.arange(60_000)).astype(np.complex64) * np.float32(0.5)
    outputs = []
    for run, (spp, pieces, rx_chunk) in enumerate([(1000, 3, 7000), (4096, 11, 12345)]):
        addr = f"inproc://det{free_port}-{run}"
        rx = vusrp.open(f"type=zmq,addr={addr},rate=1e6,noise_dbfs=-40", rng=np.random.default_rng(5))
        tx = vusrp.open(f"type=zmq,addr={addr},rate=1e6,spp={spp}")
        try:
            ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
            thread, _ = _send_in_thread(ts, np.array_split(x, pieces))
            rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
            y, _ = _recv_all(rs, chunk=rx_chunk)
            thread.join(10)
            outputs.append(y)
        finally:
            rx.close()
            tx.close()
    np.testing.assert_array_equal(outputs[0], outputs[1])
    assert not np.array_equal(outputs[0], x)  # the noise is there


def test_realtime_slow_consumer_gets_overflows_with_exact_counts(free_port):
    addr = f"inproc://rt{free_port}"
    rate = 200_000.0
    total = 60_000  # 0.3 s
    x = (np.arange(total, dtype=np.float32) / total).astype(np.complex64)  # sample i carries i/total
    rx = vusrp.open(f"type=zmq,addr={addr},rate={rate},clock=realtime,{IDEAL},gain_ref_db=30")
    tx = vusrp.open(f"type=zmq,addr={addr},rate={rate},clock=realtime,spp=1000,hwm=4")
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        thread, sent = _send_in_thread(ts, [x])
        time.sleep(0.15)  # the slow consumer: the queue (4+4 frames) overflows meanwhile
        md = RXMetadata()
        buf = np.zeros(2000, np.complex64)
        received = 0
        lost = 0
        overflows = 0
        while True:
            n = rs.recv(buf, md, 1.0)
            if md.error_code == RXMetadataErrorCode.overflow:
                overflows += 1
                lost += md.lost_samples
                continue
            if n:
                first = md.time_spec.to_ticks(rate)
                np.testing.assert_array_equal(buf[:n], x[first:first + n])  # right samples at the right times
                received += n
            if md.end_of_burst or (n == 0 and md.error_code == RXMetadataErrorCode.timeout):
                break
        thread.join(10)
        sender = ts.sink.stats
        assert sent == [total]
        assert overflows >= 1
        assert lost == sender.lost_samples > 0
        assert received + lost == total
    finally:
        rx.close()
        tx.close()


def test_malformed_frames_are_counted_logged_dropped_and_the_stream_goes_on(free_port, caplog):
    addr = f"tcp://127.0.0.1:{free_port}"
    receiver = StreamReceiver(addr, EndpointOptions(bind=True))
    ctx = zmq.Context.instance()
    evil = ctx.socket(zmq.DEALER)
    evil.linger = 0
    evil.connect(addr)
    try:
        evil.send_multipart([b"garbage"])
        evil.send_multipart([b"VUSP" + bytes([9]) + bytes(51), b""])  # unknown version
        from vusrp.wire import FrameHeader, encode_frame

        good = np.arange(10, dtype=np.float32).astype(np.complex64)
        evil.send_multipart(encode_frame(FrameHeader(num_samps=10, rate_hz=1e6), good))
        with caplog.at_level(logging.WARNING, logger="vusrp.endpoint"):
            header, samples = receiver.recv_frame(5.0)
        np.testing.assert_array_equal(samples, good)
        assert receiver.stats.bad_frames == 2
        assert "unknown wire version 9" in caplog.text
        assert sum("dropped a malformed frame" in r.message for r in caplog.records) == 2
    finally:
        evil.close()
        receiver.close()


def test_num_done_and_no_stream_command(free_port):
    addr = f"inproc://nd{free_port}"
    rx, tx = _pair(addr)
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        md = RXMetadata()
        buf = np.zeros(1000, np.complex64)
        assert rs.recv(buf, md, 0.01) == 0 and md.error_code == RXMetadataErrorCode.timeout  # not started
        x = np.full(5000, 0.25 + 0.5j, np.complex64)
        thread, _ = _send_in_thread(ts, [x], timeout=2.0)
        cmd = StreamCMD(StreamMode.num_done)
        cmd.num_samps = 2500
        rs.issue_stream_cmd(cmd)
        got = []
        while True:
            n = rs.recv(buf, md, 2.0)
            got.append(n)
            if md.end_of_burst:
                break
        assert sum(got) == 2500
        thread.join(10)
    finally:
        rx.close()
        tx.close()


def test_tx_time_jump_is_received_as_the_noise_floor_and_burst_ack(free_port):
    addr = f"inproc://jump{free_port}"
    rx = vusrp.open(f"type=zmq,addr={addr},rate=1e6,noise_dbfs=-60", rng=np.random.default_rng(1))
    tx = vusrp.open(f"type=zmq,addr={addr},rate=1e6")
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        first = np.full(1000, 0.5, np.complex64)
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        md = TXMetadata()
        md.start_of_burst = md.end_of_burst = True
        assert ts.send(first, md, 2.0) == 1000
        md.has_time_spec = True
        md.time_spec = TimeSpec(0.01)  # 10 ms later: 9000 samples of silence
        assert ts.send(first, md, 2.0) == 1000
        ack = TXAsyncMetadata()
        assert ts.recv_async_msg(ack, 0.5) and ack.event_code == TXMetadataEventCode.burst_ack
        rmd = RXMetadata()
        buf = np.zeros(11_000, np.complex64)
        total = 0
        while total < 11_000:
            n = rs.recv(buf[total:], rmd, 2.0)
            if n == 0 or rmd.error_code != RXMetadataErrorCode.none:
                break
            total += n
        assert total == 11_000
        silence = buf[1000:10_000]
        noise_power_db = 10 * np.log10(np.mean(np.abs(silence) ** 2))
        assert noise_power_db == pytest.approx(-60, abs=0.5)  # 9000 samples: +-0.5 dB is > 10 sigma
        assert np.allclose(buf[10_000:], 0.5, atol=0.01)
    finally:
        rx.close()
        tx.close()


def _tone_frequency(y: np.ndarray, rate: float) -> float:
    spectrum = np.abs(np.fft.fft(y))
    return float(np.fft.fftfreq(y.size, 1 / rate)[np.argmax(spectrum)])


def test_front_end_gain_noise_clipping_quantisation(rng):
    x = np.full(20_000, 0.01 + 0j, np.complex64)
    fe = RxFrontEnd(rng, rate_hz=1e6, center_freq_hz=1e9, gain_db=30, gain_ref_db=30, noise_dbfs=-50)
    y = fe.process(x, 0, 1e9)
    noise = y - x
    assert 10 * np.log10(np.mean(np.abs(noise) ** 2)) == pytest.approx(-50, abs=0.3)  # 20000 samples: 0.3 dB >> sigma
    fe.gain_db = 50  # +20 dB: amplitude x10, noise too (input-referred)
    y = fe.process(x, 0, 1e9)
    assert np.mean(y.real) == pytest.approx(0.1, rel=0.01)
    fe.gain_db = 76  # 0.01 * 10**(46/20) = 2.0: clipped at full scale
    y = fe.process(x, 0, 1e9)
    assert y.real.max() == 1.0 and np.abs(y.view(np.float32)).max() <= 1.0
    fe.gain_db, fe.noise_dbfs = 30, None
    q = fe.to_cpu(fe.process(np.array([0.3 + 0.7j, -1.5 + 0.001j], np.complex64), 0, 1e9), "sc16")
    assert q.dtype == np.int16 and q.shape == (2, 2)
    assert np.all(q % 16 == 0)  # 12 bits in the MSBs
    # the nearest 12-bit code in UHD's sc16 scale (32767 / 16 codes per unit), saturating at -2048..2047
    per_unit = 32767 / 16
    np.testing.assert_array_equal(q, [[round(0.3 * per_unit) * 16, round(0.7 * per_unit) * 16], [-2048 * 16, 2 * 16]])


def test_front_end_noise_is_chunking_independent():
    x = np.zeros(10_000, np.complex64)
    one = RxFrontEnd(np.random.default_rng(3), noise_dbfs=-30).process(x, 0, 0.0)
    fe = RxFrontEnd(np.random.default_rng(3), noise_dbfs=-30)
    parts = [fe.process(x[a:b], a, 0.0) for a, b in [(0, 1), (1, 4097), (4097, 10_000)]]
    np.testing.assert_array_equal(np.concatenate(parts), one)


def test_tuning_mismatch_is_a_carrier_offset_and_beyond_the_band_is_nothing(free_port):
    addr = f"inproc://tune{free_port}"
    rx, tx = _pair(addr)
    try:
        rx.set_rx_freq(TuneRequest(3.4e9))
        tx.set_tx_freq(TuneRequest(3.4e9 + 50e3))  # 50 kHz above the RX
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        x = np.full(8192, 0.5, np.complex64)  # a carrier at the TX centre
        thread, _ = _send_in_thread(ts, [x])
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        y, _ = _recv_all(rs)
        thread.join(10)
        assert _tone_frequency(y, 1e6) == pytest.approx(50e3, abs=1e6 / 8192)
        assert y.size == x.size
        # the RX band limit rings at the burst's edges (about 16 samples) and has ~4e-4 passband ripple
        np.testing.assert_allclose(np.abs(y[64:-64]), 0.5, rtol=1e-3)
        rx.set_rx_freq(TuneRequest(3.4e9 + 50e3, -50e3))  # LO offset: the DSP takes it up, signal at DC
        assert rx.get_rx_freq() == pytest.approx(3.4e9 + 50e3)
        rx.set_rx_freq(3.0e9)  # 400 MHz away, far outside 1 MS/s
        thread, _ = _send_in_thread(ts, [x])
        y, _ = _recv_all(rs)
        thread.join(10)
        assert y.size == x.size and not np.any(y)
    finally:
        rx.close()
        tx.close()


def test_rate_mismatch_is_resampled_with_exact_timing(free_port):
    addr = f"inproc://rate{free_port}"
    rx = vusrp.open(f"type=zmq,addr={addr},rate=1.5e6,{IDEAL}")
    tx = vusrp.open(f"type=zmq,addr={addr},rate=1e6")
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("fc32")), rx.get_rx_stream(StreamArgs("fc32"))
        n = 30_000
        x = (0.5 * np.exp(2j * np.pi * 20e3 * np.arange(n) / 1e6)).astype(np.complex64)
        thread, _ = _send_in_thread(ts, np.array_split(x, 5))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        y, _ = _recv_all(rs)
        thread.join(10)
        assert abs(y.size - n * 1.5) <= 40  # the filter's tail is still in flight at EOB
        t = np.arange(y.size) / 1.5e6
        expected = 0.5 * np.exp(2j * np.pi * 20e3 * t)
        assert np.max(np.abs(y[500:-500] - expected[500:-500])) < 0.01  # passband ripple, not timing
    finally:
        rx.close()
        tx.close()


def test_sc16_stream_end_to_end(free_port):
    addr = f"inproc://sc16{free_port}"
    rx, tx = _pair(addr)
    try:
        ts, rs = tx.get_tx_stream(StreamArgs("sc16")), rx.get_rx_stream(StreamArgs("sc16"))
        x = (np.arange(4000, dtype=np.int16).reshape(-1, 2) * 8 - 8000).astype(np.int16)
        thread, _ = _send_in_thread(ts, [x])
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        buf = np.zeros((2000, 2), np.int16)
        md = RXMetadata()
        n = rs.recv(buf, md, 5.0)
        thread.join(10)
        assert n == 2000 and md.end_of_burst
        from vusrp.frontend import sc16_scale
        expected = (np.rint(x.astype(np.float32) / np.float32(32767) * np.float32(sc16_scale(12))) * 16).astype(np.int16)
        on_grid = x % 16 == 0
        np.testing.assert_array_equal(buf[on_grid], x[on_grid])
        np.testing.assert_array_equal(buf, expected)
    finally:
        rx.close()
        tx.close()


def test_device_settings_have_uhd_semantics():
    dev = vusrp.open("type=zmq,addr=inproc://settings")
    dev.set_rx_rate(2e6)
    assert dev.get_rx_rate() == 2e6
    result = dev.set_rx_freq(TuneRequest(3.4e9, 1e6))
    assert result.actual_rf_freq == 3.401e9 and dev.get_rx_freq() == 3.4e9
    dev.set_rx_gain(100)
    assert dev.get_rx_gain() == dev.get_rx_gain_range().stop() == 76
    dev.set_rx_antenna("TX/RX")
    assert dev.get_rx_antenna() == "TX/RX"
    with pytest.raises(vusrp.ConfigError, match="antenna"):
        dev.set_rx_antenna("J3")
    dev.set_time_now(TimeSpec(12.5))
    assert dev.get_time_now().get_real_secs() == 12.5
    with pytest.raises(vusrp.ConfigError, match="clock="):
        vusrp.open("type=zmq,clock=fast")
    with pytest.raises(vusrp.ConfigError, match="not key=value"):
        vusrp.open("type=zmq,addr")


def test_sender_blocks_without_credit_and_times_out(free_port):
    sender = StreamSender(f"tcp://127.0.0.1:{free_port}", rate_hz=1e6)
    try:
        assert sender.send(np.zeros(10, np.complex64), timeout_s=0.05) == 0  # nobody granted anything
    finally:
        sender.close(0)
