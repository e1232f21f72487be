"""SigMF time: ``core:global_index`` is written by RX and TX recordings and read back by a replay.

Before, a replay (``SigMFSource``, ``type=file``) stamped its first sample tick 0 whatever the
recording said, so a TX recording made at UNIX time (``core:global_index`` 3.4e15) replayed at
0 s, and an RX recording wrote no time at all.
"""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
import zmq
from sigmf import validate as sigmf_validate
from sigmf.sigmffile import SigMFFile

import vusrp
from vusrp import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TXMetadata
from vusrp.cli import main as vusrp_main
from vusrp.errors import InputError
from vusrp.sigmf_io import SigMFRecorder, SigMFSource, meta_path, record
from vusrp.wire import Flag, Format, FrameHeader, Kind, decode_frame, encode_frame

from tests.frame_sources import take_burst

__all__: list[str] = []

RATE = 1e6
FREQ = 3.4e9
UNIX_TICKS = 1_700_000_000 * 1_000_000  # 1.7e9 s at 1 MS/s


def _ticks_of_frames(source: SigMFSource) -> list[tuple[int, int, int]]:
    """(time_ticks, num_samps, lost_samps) of every frame the source gives."""
    out = []
    while (got := source.recv_frame(0.0)) is not None:
        header, _ = got
        out.append((header.time_ticks, header.num_samps, header.lost_samps))
    return out


def test_recorder_writes_the_tick_of_each_capture_counting_lost_samples_and_replay_reads_it(tmp_path):
    with SigMFRecorder(tmp_path / "r", "fc32", RATE, FREQ) as rec:
        rec.annotate_overflow(7)          # before sample 0: part of the first sample's own tick
        rec.set_start_ticks(UNIX_TICKS)
        rec.write(np.ones(100, np.complex64))
        rec.annotate_overflow(50)         # 50 samples missing between sample 99 and sample 100
        rec.write(np.ones(100, np.complex64))
        rec.set_frequency(FREQ + 1e3)
        rec.write(np.ones(100, np.complex64))
    metadata = json.loads(meta_path(tmp_path / "r").read_text())
    sigmf_validate.validate(metadata, SigMFFile().get_schema())
    assert [(c["core:sample_start"], c["core:global_index"]) for c in metadata["captures"]] == [
        (0, UNIX_TICKS), (100, UNIX_TICKS + 150), (200, UNIX_TICKS + 250)]
    frames = _ticks_of_frames(SigMFSource(tmp_path / "r"))
    assert frames == [(UNIX_TICKS, 100, 7), (UNIX_TICKS + 150, 100, 50), (UNIX_TICKS + 250, 100, 0)]


def test_a_recording_without_global_index_still_replays_from_tick_0(tmp_path):
    with SigMFRecorder(tmp_path / "r", "fc32", RATE, FREQ) as rec:
        rec.write(np.ones(100, np.complex64))
        rec.annotate_overflow(50)
        rec.write(np.ones(100, np.complex64))
    assert "core:global_index" not in json.loads(meta_path(tmp_path / "r").read_text())["captures"][0]
    assert _ticks_of_frames(SigMFSource(tmp_path / "r")) == [(0, 100, 0), (150, 100, 50)]


@pytest.mark.parametrize("bad", ["12", -1, 1.5, True, 1 << 63])
def test_a_bad_global_index_is_an_input_error_naming_the_capture(tmp_path, bad):
    with SigMFRecorder(tmp_path / "r", "fc32", RATE, FREQ) as rec:
        rec.write(np.ones(10, np.complex64))
    path = meta_path(tmp_path / "r")
    metadata = json.loads(path.read_text())
    metadata["captures"][0]["core:global_index"] = bad
    path.write_text(json.dumps(metadata))
    with pytest.raises(InputError, match=r"r\.sigmf-meta: capture at sample 0 has core:global_index"):
        SigMFSource(path)


def _feed_at_unix_time(addr: str) -> None:
    """Frames at UNIX time: 1000 samples, 5000 lost, 1000 samples (a realtime sender that dropped)."""
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.linger = 2000
    sock.rcvtimeo = 5000
    sock.bind(addr)
    try:
        header, _ = decode_frame(sock.recv_multipart())  # the receiver's credit: it is connected
        assert header.kind == Kind.CREDIT
        for seq, (first, lost, flags) in enumerate([(0, 0, Flag.SOB), (6000, 5000, Flag.GAP | Flag.EOB)]):
            x = np.full(1000, 0.25, np.complex64)
            sock.send_multipart(encode_frame(FrameHeader(Kind.DATA, Format.FC32, flags, 0, 1000, seq,
                                                         UNIX_TICKS + first, lost, RATE, FREQ), x))
    finally:
        sock.close()


def _replay_events(path) -> list[tuple[int, RXMetadataErrorCode, int, int]]:
    """(n, error code, lost, tick of the first sample) of every recv of a ``type=file`` device."""
    dev = vusrp.open(f"type=file,path={path},rate={RATE},freq={FREQ},noise_dbfs=off")
    try:
        rs = dev.get_rx_stream(StreamArgs("fc32"))
        rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        buf = np.zeros(4000, np.complex64)
        md = RXMetadata()
        events = []
        while True:
            n = rs.recv(buf, md, 0.2)
            events.append((n, md.error_code, md.lost_samples, md.time_spec.to_ticks(RATE)))
            if md.end_of_burst or (n == 0 and md.error_code == RXMetadataErrorCode.timeout):
                return events
    finally:
        dev.close()


def test_rx_recording_at_unix_time_replays_at_that_time_with_its_overflow(tmp_path, free_port):
    addr = f"tcp://127.0.0.1:{free_port}"
    feeder = threading.Thread(target=_feed_at_unix_time, args=(addr,))
    feeder.start()
    dev = vusrp.open(f"type=zmq,addr={addr},rate={RATE},freq={FREQ},noise_dbfs=off")
    try:
        summary = record(dev, tmp_path / "rec", 2000, timeout_s=2.0)
    finally:
        dev.close()
        feeder.join(10)
    assert (summary["samples"], summary["lost_samples"]) == (2000, 5000)
    capture, gap = json.loads(meta_path(tmp_path / "rec").read_text())["captures"]
    assert capture["core:global_index"] == UNIX_TICKS and gap["core:global_index"] == UNIX_TICKS + 6000
    assert _replay_events(tmp_path / "rec") == [
        (1000, RXMetadataErrorCode.none, 0, UNIX_TICKS),
        (0, RXMetadataErrorCode.overflow, 5000, UNIX_TICKS + 6000),
        (1000, RXMetadataErrorCode.none, 0, UNIX_TICKS + 6000)]


def test_tx_recording_of_a_timed_burst_at_unix_time_replays_at_the_burst_time(tmp_path):
    dev = vusrp.open(f"type=file,path={tmp_path}/tx,rate={RATE},freq={FREQ}")
    burst_ticks = UNIX_TICKS + 123_456
    try:
        ts = dev.get_tx_stream(StreamArgs("fc32"))
        ts.send(np.full(1000, 0.5, np.complex64),
                TXMetadata(has_time_spec=True, time_spec=TimeSpec.from_ticks(burst_ticks, RATE),
                           start_of_burst=True, end_of_burst=True))
    finally:
        dev.close()
    assert _replay_events(tmp_path / "tx") == [(1000, RXMetadataErrorCode.none, 0, burst_ticks)]


def test_cli_replay_of_a_unix_time_recording_starts_at_tick_0_and_keeps_its_gaps(tmp_path, free_port, capsys):
    """``python -m vusrp replay`` sends the recording's first sample at the device's tick 0 (as a
    recording without a time did), not at 1.7e9 s, which a device at 0 would wait for."""
    with SigMFRecorder(tmp_path / "r", "fc32", RATE, FREQ) as rec:
        rec.set_start_ticks(UNIX_TICKS)
        rec.write(np.full(1000, 0.5, np.complex64))
        rec.annotate_overflow(500)
        rec.write(np.full(1000, 0.25, np.complex64))
    addr = f"inproc://replay-unix-{free_port}"
    rx = vusrp.open(f"type=zmq,addr={addr},rate={RATE},freq={FREQ},noise_dbfs=off")
    rs = rx.get_rx_stream(StreamArgs("fc32"))
    rs.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    thread, received = take_burst(rs, RATE)
    assert vusrp_main(["replay", "--in", str(tmp_path / "r"), "--device", f"type=zmq,addr={addr}", "--json"]) == 0
    thread.join(10)
    rx.close()
    assert json.loads(capsys.readouterr().out)["lost_samples"] == 500
    y = np.concatenate([r[1] for r in received])
    assert received[0][0] == 0 and y.size == 2500
    np.testing.assert_array_equal(y[:1000], 0.5)
    np.testing.assert_array_equal(y[1000:1500], 0)
    np.testing.assert_array_equal(y[1500:], 0.25)
