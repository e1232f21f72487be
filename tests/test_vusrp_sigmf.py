"""SigMF: recording streams (cf32_le / ci16_le, gaps and overflows annotated) and replaying them (type=file)."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
import zmq
from sigmf import sigmffile

import vusrp
from vusrp import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TXMetadata
from vusrp.cli import main as vusrp_main
from vusrp.sigmf_io import SigMFRecorder, data_path, meta_path, record
from vusrp.wire import Flag, Format, FrameHeader, Kind, decode_frame, encode_frame

from tests.frame_sources import take_burst

RATE = 1e6
FREQ = 3.4e9


def _ramp(first: int, n: int) -> np.ndarray:
    return (np.arange(first, first + n, dtype=np.float32) * np.float32(2.0**-17)).astype(np.complex64)


def _feed_with_a_gap(addr: str, fmt: int = Format.FC32) -> None:
    """Frames 0..999, then (5000 lost) 6000..6999, as a realtime sender that dropped frames sends them."""
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.linger = 2000
    sock.rcvtimeo = 5000
    sock.bind(addr)
    try:
        header, _ = decode_frame(sock.recv_multipart())  # the receiver's credit: it is connected
        assert header.kind == Kind.CREDIT
        for seq, (first, lost, flags) in enumerate([(0, 0, Flag.SOB), (6000, 5000, Flag.GAP | Flag.EOB)]):
            x = _ramp(first, 1000)
            if fmt == Format.SC16:
                x = np.rint(x.view(np.float32).reshape(-1, 2) * 32767).astype(np.int16)
            sock.send_multipart(encode_frame(FrameHeader(Kind.DATA, fmt, flags, 0, 1000, seq, first - 0, lost, RATE,
                                                         FREQ), x))
    finally:
        sock.close()


@pytest.mark.parametrize("cpu_format, datatype", [("fc32", "cf32_le"), ("sc16", "ci16_le")])
def test_record_annotates_overflows_and_replay_reports_them_again(tmp_path, free_port, cpu_format, datatype):
    addr = f"tcp://127.0.0.1:{free_port}"
    feeder = threading.Thread(target=_feed_with_a_gap, args=(addr,))
    feeder.start()
    dev = vusrp.open(f"type=zmq,addr={addr},rate={RATE},freq={FREQ},noise_dbfs=off")
    try:
        summary = record(dev, tmp_path / "rec", 2000, cpu_format=cpu_format, timeout_s=2.0)
    finally:
        dev.close()
        feeder.join(10)
    assert summary == {"path": str(tmp_path / "rec.sigmf-meta"), "samples": 2000, "overflows": 1, "lost_samples": 5000}
    handle = sigmffile.fromfile(str(tmp_path / "rec.sigmf-meta"))
    handle.validate()
    assert handle.get_global_field("core:datatype") == datatype
    assert handle.get_global_field("core:sample_rate") == RATE
    capture, gap = handle.get_captures()
    assert capture["core:frequency"] == FREQ and capture["core:datetime"].endswith("Z")
    assert (gap["core:sample_start"], gap["core:global_index"]) == (1000, 6000)
    (note,) = handle.get_annotations()
    assert (note["core:sample_start"], note["core:label"], note["core:comment"]) == (1000, "overflow", "lost=5000")
    per_sample = 8 if cpu_format == "fc32" else 4
    assert data_path(tmp_path / "rec").stat().st_size == 2000 * per_sample

    # replay: the same samples, the same overflow with the same count at the same place
    replay = vusrp.open(f"type=file,path={meta_path(tmp_path / 'rec')},rate={RATE},freq={FREQ},noise_dbfs=off,"
                        f"adc_bits=16")
    try:
        rs = replay.get_rx_stream(StreamArgs(cpu_format))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        shape = (4000,) if cpu_format == "fc32" else (4000, 2)
        buf = np.zeros(shape, np.complex64 if cpu_format == "fc32" else np.int16)
        md = RXMetadata()
        events = []
        while True:
            n = rs.recv(buf, md, 0.2)
            events.append((n, md.error_code, md.lost_samples, md.time_spec.to_ticks(RATE), md.end_of_burst))
            if md.end_of_burst or (n == 0 and md.error_code == RXMetadataErrorCode.timeout):
                break
    finally:
        replay.close()
    assert events == [(1000, RXMetadataErrorCode.none, 0, 0, False), (0, RXMetadataErrorCode.overflow, 5000, 6000, False),
                      (1000, RXMetadataErrorCode.none, 0, 6000, True)]
    recorded = np.fromfile(data_path(tmp_path / "rec"), "<c8" if cpu_format == "fc32" else "<i2")
    if cpu_format == "fc32":
        np.testing.assert_array_equal(recorded, np.concatenate([_ramp(0, 1000), _ramp(6000, 1000)]))
    else:
        assert np.all(recorded % 16 == 0)  # the 12-bit ADC's samples, in the int16 MSBs
        np.testing.assert_array_equal(buf[:1000].reshape(-1), recorded[2000:])  # replayed bit for bit


def test_type_file_tx_writes_a_recording_with_silence_for_time_jumps(tmp_path):
    path = tmp_path / "tx"
    dev = vusrp.open(f"type=file,path={path},rate={RATE},freq={FREQ}")
    ts = dev.get_tx_stream(StreamArgs("fc32"))
    ts.send(_ramp(0, 100), TXMetadata(start_of_burst=True), 0.1)
    ts.send(_ramp(0, 100), TXMetadata(has_time_spec=True, time_spec=TimeSpec(0.0005), end_of_burst=True), 0.1)
    dev.close()
    meta = json.loads(meta_path(path).read_text())
    assert meta["global"]["core:datatype"] == "cf32_le" and meta["captures"][0]["core:frequency"] == FREQ
    data = np.fromfile(data_path(path), np.complex64)
    assert data.size == 600
    np.testing.assert_array_equal(data[100:500], 0)
    np.testing.assert_array_equal(data[500:], _ramp(0, 100))


def test_frequency_changes_become_captures_and_replay_follows_them(tmp_path):
    with SigMFRecorder(tmp_path / "hop", "fc32", RATE, 3.4e9) as rec:
        rec.write(np.full(100, 0.5, np.complex64))
        rec.set_frequency(3.4e9 + 100e3)
        rec.write(np.full(100, 0.5, np.complex64))
    handle = sigmffile.fromfile(str(tmp_path / "hop.sigmf-meta"))
    assert [c["core:frequency"] for c in handle.get_captures()] == [3.4e9, 3.4e9 + 100e3]
    dev = vusrp.open(f"type=file,path={tmp_path / 'hop'},rate={RATE},freq=3.4e9,noise_dbfs=off")
    rs = dev.get_rx_stream(StreamArgs("fc32"))
    rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    buf = np.zeros(200, np.complex64)
    got = 0
    md = RXMetadata()
    while got < 200:
        n = rs.recv(buf[got:], md, 0.2)
        assert n
        got += n
    dev.close()
    np.testing.assert_array_equal(buf[:100], 0.5)
    # the second capture sits 100 kHz above the RX: a rotating carrier, same amplitude (away from
    # the capture edge, where the RX band limit rings for about 16 samples)
    np.testing.assert_allclose(np.abs(buf[132:168]), 0.5, rtol=1e-3)
    assert np.angle(buf[141] / buf[140]) == pytest.approx(2 * np.pi * 100e3 / RATE, abs=1e-3)


def test_a_broken_recording_is_an_input_error(tmp_path):
    meta_path(tmp_path / "bad").write_text("{not json")
    with pytest.raises(vusrp.InputError, match="malformed"):
        vusrp.open(f"type=file,path={tmp_path / 'bad'}").get_rx_stream(StreamArgs("fc32"))
    with pytest.raises(vusrp.InputError, match="not found"):
        vusrp.open(f"type=file,path={tmp_path / 'missing'}").get_rx_stream(StreamArgs("fc32"))


def test_cli_record_then_replay_into_a_receiver(tmp_path, free_port, capsys):
    addr = f"tcp://127.0.0.1:{free_port}"
    feeder = threading.Thread(target=_feed_with_a_gap, args=(addr,))
    feeder.start()
    assert vusrp_main(["record", "--device", f"type=zmq,addr={addr},noise_dbfs=off,rate={RATE},freq={FREQ}",
                       "--out", str(tmp_path / "cli"), "--samples", "2000", "--json"]) == 0
    feeder.join(10)
    assert json.loads(capsys.readouterr().out)["lost_samples"] == 5000

    addr2 = f"inproc://replay{free_port}"
    rx = vusrp.open(f"type=zmq,addr={addr2},rate={RATE},freq={FREQ},noise_dbfs=off")
    rs = rx.get_rx_stream(StreamArgs("fc32"))
    rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    thread, received = take_burst(rs, RATE)
    assert vusrp_main(["replay", "--in", str(tmp_path / "cli"), "--device", f"type=zmq,addr={addr2}", "--json"]) == 0
    thread.join(10)
    rx.close()
    summary = json.loads(capsys.readouterr().out)
    assert summary["samples"] == 2000 and summary["lost_samples"] == 5000
    y = np.concatenate([r[1] for r in received])
    assert received[0][0] == 0 and y.size == 7000  # the lost stretch comes back as silence, at its time
    np.testing.assert_array_equal(y[:1000], _ramp(0, 1000))
    np.testing.assert_array_equal(y[1000:6000], 0)
    np.testing.assert_array_equal(y[6000:], _ramp(6000, 1000))
