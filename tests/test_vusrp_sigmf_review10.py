"""Review 10 (SigMF): bit-exact sc16 replay, the SigMF gap convention, RX and TX on one file,
metadata checks, failed disk writes, overflows at one sample, resumed file streams, the
recording's own tuning, the end-of-file timeout, ``core:datetime``, archives."""

from __future__ import annotations

import datetime as dt
import errno
import json
import os
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest
from sigmf import sigmffile

import vusrp
from vusrp import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, VusrpError
from vusrp import sigmf_io
from vusrp.cli import main as vusrp_main
from vusrp.errors import ConfigError, InputError
from vusrp.frontend import fc32_from_sc16, sc16_from_fc32
from vusrp.sigmf_io import SigMFRecorder, SigMFSource, data_path, meta_path, record

__all__: list[str] = []

RATE = 1e6
FREQ = 915e6
IDEAL = "noise_dbfs=off"


def _ramp(n: int) -> np.ndarray:
    return ((np.arange(n) % 997) / 1000 + 0.001j * (np.arange(n) % 13)).astype(np.complex64)


def _write(base, x, fmt="fc32", rate=RATE, freq=FREQ, start_ticks=None, gaps=()):
    """A recording of *x* with overflows ``(at_sample, lost)`` (before sample ``at``)."""
    with SigMFRecorder(base, fmt, rate, freq) as rec:
        if start_ticks is not None:
            rec.set_start_ticks(start_ticks)
        position = 0
        for at, lost in gaps:
            rec.write(x[position:at])
            rec.annotate_overflow(lost)
            position = at
        rec.write(x[position:])
    return base


def _replay(args, fmt="fc32", n=8192, timeout=0.05, cmd=None):
    """Every recv of a ``type=file`` device until its end: (samples, events, streamer)."""
    dev = vusrp.open(args)
    st = dev.get_rx_stream(StreamArgs(fmt))
    st.issue_stream_cmd(cmd or StreamCMD(StreamMode.start_cont))
    buf = np.zeros((n,) if fmt == "fc32" else (n, 2), np.complex64 if fmt == "fc32" else np.int16)
    md = RXMetadata()
    out, events = [], []
    for _ in range(1000):
        got = st.recv(buf, md, timeout)
        events.append((got, md.error_code, md.lost_samples, md.time_spec.to_ticks(dev.get_rx_rate())))
        if got:
            out.append(buf[:got].copy())
        if md.error_code == RXMetadataErrorCode.timeout:
            break
    dev.close()
    empty = np.zeros((0,) if fmt == "fc32" else (0, 2), buf.dtype)
    return (np.concatenate(out) if out else empty), events, st


# 1. sc16 bit for bit ------------------------------------------------------------------------
@pytest.mark.parametrize("bits", [12, 16, 8])
def test_every_code_on_the_adc_grid_survives_fc32_and_back(bits):
    step = 1 << (16 - bits)
    k = np.arange(-(1 << (bits - 1)), 1 << (bits - 1))
    codes = np.stack([k * step, -(k + 1) * step], axis=1).astype(np.int16)
    np.testing.assert_array_equal(sc16_from_fc32(fc32_from_sc16(codes), bits), codes)


def test_fc32_input_is_still_quantised_to_12_bits_at_full_scale():
    x = np.array([1.0 + 0.7j, -1.0 + 0.3j, 2.0 - 2.0j, 1e-5 + 0j], np.complex64)
    q = sc16_from_fc32(x, 12)
    assert np.all(q % 16 == 0)
    # 1.0 is 2047.9 codes: the top code 2047 by saturation, -1.0 the bottom one, -2048
    np.testing.assert_array_equal(q, [[2047 * 16, 1434 * 16], [-2048 * 16, 614 * 16],
                                      [2047 * 16, -2048 * 16], [0, 0]])


def test_a_12_bit_ci16_recording_replays_bit_for_bit_as_sc16(tmp_path, rng):
    k = rng.integers(-2048, 2048, size=(50_000, 2))
    k[:2] = [[-2048, 2047], [2047, -2048]]  # both ends of the 12-bit range
    x = (k * 16).astype(np.int16)
    base = _write(tmp_path / "r12", x, fmt="sc16")
    y, _, _ = _replay(f"type=file,path={base},rate={RATE},freq={FREQ},{IDEAL}", "sc16")  # adc_bits=12
    np.testing.assert_array_equal(y, x)


def test_a_16_bit_ci16_recording_replays_bit_for_bit_with_adc_bits_16(tmp_path, rng):
    x = rng.integers(-32768, 32768, size=(20_000, 2)).astype(np.int16)
    x[0] = [-32768, 32767]
    base = _write(tmp_path / "r16", x, fmt="sc16")
    y, _, _ = _replay(f"type=file,path={base},rate={RATE},freq={FREQ},{IDEAL},adc_bits=16", "sc16")
    np.testing.assert_array_equal(y, x)


# 2. the SigMF gap convention -------------------------------------------------------------------
def test_an_overflow_starts_a_capture_whose_global_index_and_datetime_jump(tmp_path):
    base = _write(tmp_path / "g", _ramp(1000), start_ticks=5000, gaps=[(400, 250)])
    handle = sigmffile.fromfile(str(meta_path(base)))
    handle.validate()
    first, gap = handle.get_captures()
    assert (first["core:sample_start"], first["core:global_index"]) == (0, 5000)
    assert (gap["core:sample_start"], gap["core:global_index"], gap["core:frequency"]) == (400, 5650, FREQ)

    def when(c):
        return dt.datetime.strptime(c["core:datetime"], "%Y-%m-%dT%H:%M:%S.%fZ")

    assert (when(gap) - when(first)).total_seconds() == pytest.approx(650 / RATE, abs=2e-6)
    (note,) = handle.get_annotations()
    assert (note["core:sample_start"], note["core:comment"]) == (400, "lost=250")
    # replayed: one overflow of 250 (the capture and the annotation say the same loss once)
    y, events, st = _replay(f"type=file,path={base},{IDEAL}")
    np.testing.assert_array_equal(y, _ramp(1000))
    assert (0, RXMetadataErrorCode.overflow, 250, 5650) in events
    assert (st.overflows, st.lost_samples) == (1, 250)


def test_a_global_index_jump_in_a_plain_sigmf_recording_is_a_gap_not_samples(tmp_path):
    from sigmf import SigMFFile

    x = _ramp(1000)
    raw = tmp_path / "spec.sigmf-data"
    x.tofile(raw)
    handle = SigMFFile(data_file=str(raw), global_info={"core:datatype": "cf32_le", "core:sample_rate": RATE,
                                                       "core:version": "1.0.0"})
    handle.add_capture(0, metadata={"core:global_index": 0, "core:frequency": FREQ})
    handle.add_capture(500, metadata={"core:global_index": 1000, "core:frequency": FREQ})
    handle.tofile(str(tmp_path / "spec.sigmf-meta"), overwrite=True)
    y, events, st = _replay(f"type=file,path={tmp_path / 'spec'},rate={RATE},freq={FREQ}")
    assert y.size == 1000  # the file's samples, no invented noise
    assert [e for e in events if e[0] or e[1] != RXMetadataErrorCode.timeout] == [
        (500, RXMetadataErrorCode.none, 0, 0), (0, RXMetadataErrorCode.overflow, 500, 1000),
        (500, RXMetadataErrorCode.none, 0, 1000)]
    assert (st.overflows, st.lost_samples) == (1, 500)


# 3. RX and TX on one file -------------------------------------------------------------------------
def test_a_tx_stream_cannot_overwrite_the_recording_its_device_replays(tmp_path):
    base = _write(tmp_path / "both", _ramp(5000))
    before = data_path(base).read_bytes()
    dev = vusrp.open(f"type=file,path={base},{IDEAL}")
    try:
        rx = dev.get_rx_stream(StreamArgs("fc32"))
        with pytest.raises(ConfigError, match=r"both\.sigmf-data is open for replay"):
            dev.get_tx_stream(StreamArgs("fc32"))
        assert data_path(base).read_bytes() == before
        rx.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        buf, md = np.zeros(5000, np.complex64), RXMetadata()
        assert rx.recv(buf, md, 0.1) == 5000
        np.testing.assert_array_equal(buf, _ramp(5000))
    finally:
        dev.close()
    # closed: the path may be written again
    with SigMFRecorder(base, "fc32", RATE, FREQ) as rec:
        rec.write(np.ones(10, np.complex64))


def test_a_recording_being_written_cannot_be_replayed(tmp_path):
    base = _write(tmp_path / "tx", _ramp(100))  # an old recording, being written over by a TX stream
    dev = vusrp.open(f"type=file,path={base},rate={RATE},freq={FREQ}")
    try:
        dev.get_tx_stream(StreamArgs("fc32"))
        with pytest.raises(ConfigError, match="being recorded"):
            dev.get_rx_stream(StreamArgs("fc32"))
    finally:
        dev.close()


def test_cli_record_into_the_recording_it_replays_is_refused(tmp_path, capsys):
    base = _write(tmp_path / "self", _ramp(3000))
    before = data_path(base).read_bytes(), meta_path(base).read_text()
    assert vusrp_main(["record", "--device", f"type=file,path={base}", "--out", str(base), "--samples", "1000"]) == 2
    assert "open for replay" in capsys.readouterr().err
    assert (data_path(base).read_bytes(), meta_path(base).read_text()) == before
    assert SigMFSource(base).total == 3000


# 4. metadata checked at open -------------------------------------------------------------------
_BROKEN = [
    ("core:sample_rate", lambda m: m["global"].pop("core:sample_rate")),
    ("core:sample_rate", lambda m: m["global"].__setitem__("core:sample_rate", "abc")),
    ("core:sample_rate", lambda m: m["global"].__setitem__("core:sample_rate", 0)),
    ("core:sample_rate", lambda m: m["global"].__setitem__("core:sample_rate", float("nan"))),
    ("core:sample_rate", lambda m: m["global"].__setitem__("core:sample_rate", float("inf"))),
    ("core:frequency", lambda m: m["captures"][0].__setitem__("core:frequency", "x")),
    ("core:sample_start", lambda m: m["captures"][0].pop("core:sample_start")),
    ("core:sample_start", lambda m: m["captures"].append({"core:sample_start": "5"})),
    ("core:sample_start", lambda m: m["captures"].append({"core:sample_start": -5})),
    ("core:num_channels", lambda m: m["global"].__setitem__("core:num_channels", 2)),
]


def _broken(tmp_path, edit):
    base = _write(tmp_path / "bad", _ramp(100))
    metadata = json.loads(meta_path(base).read_text())
    metadata["global"].pop("core:sha512")
    edit(metadata)
    meta_path(base).write_text(json.dumps(metadata))  # NaN/Infinity as Python's json writes them
    return base


@pytest.mark.parametrize("field, edit", _BROKEN)
def test_a_bad_metadata_field_is_an_input_error_naming_the_file_and_the_field(tmp_path, field, edit):
    base = _broken(tmp_path, edit)
    with pytest.raises(InputError, match=rf"bad\.sigmf-meta.*{field}"):
        SigMFSource(base)
    with pytest.raises(InputError, match=rf"bad\.sigmf-meta.*{field}"):
        vusrp.open(f"type=file,path={base},rate={RATE},freq={FREQ}").get_rx_stream(StreamArgs("fc32"))


@pytest.mark.parametrize("field, edit", [_BROKEN[0], _BROKEN[6]])
def test_cli_replay_of_a_broken_recording_exits_2_with_the_message(tmp_path, capsys, field, edit):
    base = _broken(tmp_path, edit)
    assert vusrp_main(["replay", "--in", str(base), "--device", "type=zmq,addr=inproc://review10-none"]) == 2
    err = capsys.readouterr().err
    assert "bad.sigmf-meta" in err and field in err and "Traceback" not in err


# 5. a failed disk write ------------------------------------------------------------------------
class _FullAfter:
    """A raw file that takes *room* bytes, then fails as a full disk does."""

    def __init__(self, raw, room: int) -> None:
        self.raw, self.room = raw, room

    def write(self, data) -> int:
        if self.room <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = min(len(data), self.room)
        self.room -= n
        return self.raw.write(data[:n])

    def __getattr__(self, name):
        return getattr(self.raw, name)


def test_a_failed_write_is_a_package_error_and_the_metadata_says_incomplete(tmp_path):
    rec = SigMFRecorder(tmp_path / "full", "fc32", RATE, FREQ)
    rec._file = _FullAfter(rec._file, 1003)  # 125 whole samples and 3 bytes of the next
    rec.write(np.ones(100, np.complex64))
    with pytest.raises(VusrpError, match=r"full\.sigmf-data") as info:
        rec.write(np.ones(100, np.complex64))
    assert isinstance(info.value, OSError) and "No space left" in str(info.value)
    with pytest.raises(VusrpError, match="failed earlier"):
        rec.write(np.ones(10, np.complex64))
    rec.close()
    assert data_path(tmp_path / "full").stat().st_size == 125 * 8  # cut to whole samples
    metadata = json.loads(meta_path(tmp_path / "full").read_text())
    assert "core:sha512" not in metadata["global"]
    assert "INCOMPLETE" in metadata["global"]["core:description"]
    assert {"core:sample_start": 125, "core:label": "incomplete"}.items() <= metadata["annotations"][-1].items()
    assert SigMFSource(tmp_path / "full").total == 125


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_record_onto_a_full_disk_raises_naming_the_data_file(tmp_path):
    os.symlink("/dev/full", tmp_path / "f.sigmf-data")
    rec = SigMFRecorder(tmp_path / "f", "fc32", RATE, FREQ)
    with pytest.raises(sigmf_io.SigMFWriteError, match=r"f\.sigmf-data"):
        rec.write(np.zeros(16384, np.complex64))
    rec.close()
    assert "core:sha512" not in json.loads(meta_path(tmp_path / "f").read_text())["global"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE as on Linux")
def test_cli_record_past_a_file_size_limit_exits_1_and_marks_the_recording(tmp_path):
    import resource
    import signal

    source = _write(tmp_path / "src", _ramp(50_000))

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, resource.RLIM_INFINITY))

    out = tmp_path / "lim"
    proc = subprocess.run([sys.executable, "-B", "-m", "vusrp", "record", "--device", f"type=file,path={source}",
                           "--out", str(out), "--samples", "50000"], capture_output=True, text=True,
                          preexec_fn=limit, timeout=120, cwd=os.path.dirname(os.path.dirname(__file__)))
    assert proc.returncode == 1, proc.stderr
    assert "lim.sigmf-data" in proc.stderr and "Traceback" not in proc.stderr
    metadata = json.loads(meta_path(out).read_text())
    assert "core:sha512" not in metadata["global"] and "INCOMPLETE" in metadata["global"]["core:description"]
    assert SigMFSource(out).total == 300_000 // 8


# 7. two overflows at one sample -----------------------------------------------------------------
def test_two_overflows_before_the_same_sample_add_up_on_replay(tmp_path):
    with SigMFRecorder(tmp_path / "two", "fc32", RATE, FREQ) as rec:
        rec.write(np.full(1000, 0.5, np.complex64))
        rec.annotate_overflow(100)
        rec.annotate_overflow(50)
        rec.write(np.full(1000, 0.5, np.complex64))
    y, events, st = _replay(f"type=file,path={tmp_path / 'two'},{IDEAL}")
    assert y.size == 2000 and (0, RXMetadataErrorCode.overflow, 150, 1150) in events
    assert st.lost_samples == 150


# 8. a file stream resumes where it stopped ------------------------------------------------------
def _num_done(n, at=None):
    cmd = StreamCMD(StreamMode.num_done)
    cmd.num_samps = n
    if at is not None:
        cmd.stream_now = False
        cmd.time_spec = TimeSpec.from_ticks(at, RATE)
    return cmd


def test_repeated_num_done_on_a_lockstep_file_reads_on_contiguously(tmp_path):
    x = _ramp(50_000)
    dev = vusrp.open(f"type=file,path={_write(tmp_path / 'nd', x)},{IDEAL}")
    st = dev.get_rx_stream(StreamArgs("fc32"))
    buf, md = np.zeros(1000, np.complex64), RXMetadata()
    for k in range(3):
        st.issue_stream_cmd(_num_done(1000))
        assert st.recv(buf, md, 0.05) == 1000 and md.end_of_burst
        assert md.time_spec.to_ticks(RATE) == 1000 * k
        np.testing.assert_array_equal(buf, x[1000 * k:1000 * (k + 1)])
    # stop and start again: the next samples, not the next frame's
    st.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    assert st.recv(buf[:500], md, 0.05) == 500
    st.issue_stream_cmd(StreamCMD(StreamMode.stop_cont))
    st.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    assert st.recv(buf, md, 0.05) == 1000 and md.time_spec.to_ticks(RATE) == 3500
    np.testing.assert_array_equal(buf, x[3500:4500])
    dev.close()


def test_a_timed_start_after_a_num_done_on_a_file_takes_the_samples_at_its_time(tmp_path):
    x = _ramp(50_000)
    dev = vusrp.open(f"type=file,path={_write(tmp_path / 'nd', x)},{IDEAL}")
    st = dev.get_rx_stream(StreamArgs("fc32"))
    buf, md = np.zeros(1000, np.complex64), RXMetadata()
    st.issue_stream_cmd(_num_done(1000))
    assert st.recv(buf, md, 0.05) == 1000
    st.issue_stream_cmd(_num_done(100, at=3000))
    assert st.recv(buf, md, 0.05) == 100 and md.time_spec.to_ticks(RATE) == 3000
    np.testing.assert_array_equal(buf[:100], x[3000:3100])
    st.issue_stream_cmd(_num_done(100, at=2000))  # the next sample is 3100: too late
    assert st.recv(buf, md, 0.05) == 0 and md.error_code == RXMetadataErrorCode.late
    dev.close()


# 9. the recording's own rate and frequency --------------------------------------------------------
def test_type_file_without_rate_or_freq_takes_the_recordings(tmp_path):
    x = (0.3 * np.exp(2j * np.pi * 0.01 * np.arange(20_000))).astype(np.complex64)
    base = _write(tmp_path / "own", x, rate=2e6, freq=915e6)
    dev = vusrp.open(f"type=file,path={base}")
    assert (dev.get_rx_rate(), dev.get_rx_freq()) == (2e6, 915e6)
    dev.close()
    y, _, _ = _replay(f"type=file,path={base},{IDEAL}")
    np.testing.assert_array_equal(y, x)
    dev = vusrp.open(f"type=file,path={base},freq=916e6")  # explicit args still win
    assert (dev.get_rx_rate(), dev.get_rx_freq()) == (2e6, 916e6)
    dev.close()
    dev = vusrp.open(f"type=file,path={tmp_path / 'not_yet'}")  # a recording a TX stream will write
    assert dev.get_rx_rate() == 1e6
    dev.close()


# 10. the end of the file waits the whole timeout ----------------------------------------------
def test_recv_at_the_end_of_a_file_waits_its_whole_timeout(tmp_path):
    dev = vusrp.open(f"type=file,path={_write(tmp_path / 'end', _ramp(100))},{IDEAL}")
    st = dev.get_rx_stream(StreamArgs("fc32"))
    st.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    buf, md = np.zeros(1000, np.complex64), RXMetadata()
    assert st.recv(buf, md, 0.05) == 100 and md.end_of_burst
    started = time.monotonic()
    assert st.recv(buf, md, 0.3) == 0
    assert md.error_code == RXMetadataErrorCode.timeout
    assert time.monotonic() - started >= 0.3  # sleep() never returns early
    dev.close()


# 11. core:datetime of the first sample --------------------------------------------------------
class _Clock:
    """``sigmf_io.time`` with a wall clock the test sets."""

    now = 1_000_000_000.0

    @classmethod
    def time(cls) -> float:
        return cls.now

    def __getattr__(self, name):
        return getattr(time, name)


def test_core_datetime_is_when_the_first_sample_is_written(tmp_path, monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(sigmf_io, "time", clock)
    _Clock.now = 1_700_000_000.0
    rec = SigMFRecorder(tmp_path / "dt", "fc32", RATE, FREQ)
    _Clock.now = 1_700_000_002.5  # the first sample comes 2.5 s after the recorder was made
    rec.write(np.ones(10, np.complex64))
    rec.close()
    (capture,) = json.loads(meta_path(tmp_path / "dt").read_text())["captures"]
    assert capture["core:datetime"] == "2023-11-14T22:13:22.500000Z"


def test_record_takes_core_datetime_from_a_unix_time_spec(tmp_path):
    class Streamer:
        def issue_stream_cmd(self, cmd):
            pass

        def recv(self, buf, md, timeout):
            md.reset()
            buf[:] = 0.1
            md.has_time_spec = True
            md.time_spec = TimeSpec(1_700_000_000.25)
            return buf.shape[0]

    class Device:
        def get_rx_stream(self, args):
            return Streamer()

        def get_rx_rate(self):
            return RATE

        def get_rx_freq(self):
            return FREQ

    out = record(Device(), tmp_path / "unix", 100, time_is_unix=True)
    (capture,) = json.loads(Path(out["path"]).read_text())["captures"]
    assert capture["core:datetime"] == "2023-11-14T22:13:20.250000Z"
    assert capture["core:global_index"] == 1_700_000_000_250_000


# 12. archives and suffixes in any case --------------------------------------------------------
def test_type_file_reads_a_sigmf_archive_and_upper_case_suffixes(tmp_path, rng):
    x = (rng.integers(-2048, 2048, size=(3000, 2)) * 16).astype(np.int16)
    base = _write(tmp_path / "pair", x, fmt="sc16", rate=2e6)
    archive = sigmffile.fromfile(str(meta_path(base))).archive(str(tmp_path / "arc.sigmf"))
    for path in (archive, tmp_path / "arc", str(meta_path(base)).replace(".sigmf-meta", ".SIGMF-META")):
        y, _, _ = _replay(f"type=file,path={path},{IDEAL}", "sc16")
        np.testing.assert_array_equal(y, x)
    dev = vusrp.open(f"type=file,path={archive}")
    assert dev.get_rx_rate() == 2e6
    dev.close()


def test_a_compressed_or_corrupt_archive_is_an_input_error_saying_what_to_do(tmp_path):
    base = _write(tmp_path / "pair", _ramp(1000))
    with tarfile.open(tmp_path / "gz.sigmf", "w:gz") as tar:
        tar.add(meta_path(base), arcname="gz/gz.sigmf-meta")
        tar.add(data_path(base), arcname="gz/gz.sigmf-data")
    with pytest.raises(InputError, match=r"gz\.sigmf.*extract"):
        SigMFSource(tmp_path / "gz.sigmf")
    archive = sigmffile.fromfile(str(meta_path(base))).archive(str(tmp_path / "bad.sigmf"))
    raw = bytearray(Path(archive).read_bytes())
    at = raw.index(np.asarray(_ramp(1000)[500:502]).tobytes())
    raw[at] ^= 0xFF
    Path(archive).write_bytes(bytes(raw))
    with pytest.raises(InputError, match="core:sha512"):
        SigMFSource(archive)
    with pytest.raises(InputError, match=r"missing\.sigmf not found"):
        SigMFSource(tmp_path / "missing.sigmf")


@pytest.mark.parametrize("fmt, bad", [("fc32", np.zeros(4, np.complex128)), ("fc32", np.zeros(4, np.float32)),
                                      ("sc16", np.zeros((4, 2), np.float64)), ("sc16", np.zeros(8, np.int16))])
def test_the_recorder_refuses_samples_of_another_type(tmp_path, fmt, bad):
    """complex128 or real floats were cast silently (floats truncated to int16 in sc16)."""
    from vusrp.sigmf_io import SigMFRecorder

    rec = SigMFRecorder(tmp_path / "r", fmt=fmt, rate_hz=1e6, center_freq_hz=1e9)
    try:
        with pytest.raises(InputError, match=fmt):
            rec.write(bad)
        assert rec.samples_written == 0
    finally:
        rec.close()


def test_a_tx_device_writes_over_a_broken_recording(tmp_path):
    """Without rate=/freq= the device reads the recording's tuning at open; a broken one there is
    not an error (a TX stream may be about to write the path afresh); an RX stream refuses it."""
    from vusrp import TXMetadata

    base = tmp_path / "stale"
    meta_path(base).write_text("not json")  # a leftover, broken metadata file
    dev = vusrp.open(f"type=file,path={base}")
    try:
        with pytest.raises(InputError, match="stale"):
            dev.get_rx_stream(StreamArgs("fc32"))
        ts = dev.get_tx_stream(StreamArgs("fc32"))
        x = np.full(100, 0.5, np.complex64)
        assert ts.send(x, TXMetadata(start_of_burst=True, end_of_burst=True), 1.0) == 100
    finally:
        dev.close()
    assert SigMFSource(base).total == 100


def test_a_recorder_dropped_without_close_lets_go_of_its_file(tmp_path):
    """A recorder abandoned by an exception in the caller must not keep its file (by inode, which
    the file system reuses) locked against replay for the rest of the process."""
    import gc

    rec = SigMFRecorder(tmp_path / "a", "fc32", 1e6, 1e9)
    key = rec._key
    assert key in sigmf_io._RECORDING
    del rec
    gc.collect()
    assert key not in sigmf_io._RECORDING
