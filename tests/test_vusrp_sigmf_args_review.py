"""Review fixes: SigMF checksum/bounds, end-of-file overflow, strict device args, stopped recv timeout."""

from __future__ import annotations

import json

import numpy as np
import pytest

import vusrp
from vusrp import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode
from vusrp.errors import ConfigError, InputError
from vusrp.sigmf_io import SigMFRecorder, SigMFSource, data_path, meta_path


def _recording(tmp_path, n=100, end_loss=None):
    base = tmp_path / "rec"
    rec = SigMFRecorder(base, "fc32", 1e6, 2.4e9)
    rec.write((np.arange(n) + 1).astype(np.complex64))
    if end_loss is not None:
        rec.annotate_overflow(end_loss)
    rec.close()
    return base


def test_truncated_data_at_a_sample_boundary_fails_the_checksum(tmp_path):
    base = _recording(tmp_path)
    raw = data_path(base).read_bytes()
    data_path(base).write_bytes(raw[:-80])  # ten whole samples short
    with pytest.raises(InputError, match="rec.sigmf-data"):
        SigMFSource(base)


def test_capture_past_the_end_of_the_data_is_refused(tmp_path):
    base = _recording(tmp_path)
    meta = json.loads(meta_path(base).read_text())
    meta["global"].pop("core:sha512", None)
    meta["captures"].append({"core:sample_start": 500, "core:frequency": 2.5e9})
    meta_path(base).write_text(json.dumps(meta))
    with pytest.raises(InputError, match="sample_start"):
        SigMFSource(base)


def test_intact_recording_still_opens(tmp_path):
    assert SigMFSource(_recording(tmp_path)).total == 100


@pytest.mark.parametrize("args", ["type=zmq,rat=2e6", "type=file,pth=x", "type=file,path=x,pattern=pull"])
def test_unknown_device_arg_key_is_refused(args):
    key = args.split(",")[-1].split("=")[0]
    with pytest.raises(ConfigError, match=f"{key}=.*known"):
        vusrp.open(args)


def test_empty_device_arg_value_is_refused():
    with pytest.raises(ConfigError, match="addr"):
        vusrp.open("type=zmq,addr=")


def test_overflow_at_the_end_is_reported_on_replay_and_written_with_count_0(tmp_path):
    base = _recording(tmp_path, end_loss=7)
    notes = json.loads(meta_path(base).read_text())["annotations"]
    assert notes[0].get("core:sample_count", 0) == 0
    dev = vusrp.open(f"type=file,path={base}")
    st = dev.get_rx_stream(StreamArgs("fc32", "sc16"))
    st.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    md, buf = RXMetadata(), np.zeros(1000, np.complex64)
    got, lost = 0, 0
    for _ in range(5):
        n = st.recv(buf, md, 0.01)
        got += n
        if md.error_code == RXMetadataErrorCode.overflow:
            lost += md.lost_samples
    assert got == 100 and lost == 7


def test_old_recording_with_count_1_overflow_still_replays(tmp_path):
    base = _recording(tmp_path)
    meta = json.loads(meta_path(base).read_text())
    meta["annotations"] = [{"core:sample_start": 50, "core:sample_count": 1, "core:label": "overflow",
                            "core:comment": "lost=4"}]
    meta_path(base).write_text(json.dumps(meta))
    assert SigMFSource(base)._gaps == {50: 4}


def test_recv_on_a_stopped_streamer_waits_the_whole_timeout(tmp_path, monkeypatch):
    dev = vusrp.open(f"type=file,path={_recording(tmp_path)}")
    st = dev.get_rx_stream(StreamArgs("fc32", "sc16"))
    slept = []
    import vusrp.rx as rx_mod
    monkeypatch.setattr(rx_mod.time, "sleep", lambda s: slept.append(s))
    md = RXMetadata()
    assert st.recv(np.zeros(10, np.complex64), md, 3.0) == 0
    assert md.error_code == RXMetadataErrorCode.timeout and slept == [3.0]
    slept.clear()
    st.recv(np.zeros(10, np.complex64), md, 0.0)
    assert slept in ([], [0.0])
