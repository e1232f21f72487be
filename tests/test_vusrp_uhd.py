"""The real-UHD adapter (type=b200) against the real ``uhd`` module (no hardware needed)."""

from __future__ import annotations

import pytest

import vusrp
from tests.peers import need_uhd
from vusrp import b200
from vusrp.types import (RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TuneRequest,
                         TuneRequestPolicy, TXMetadata, TXMetadataEventCode)

pytestmark = pytest.mark.uhd


@pytest.fixture(scope="module")
def uhd():
    need_uhd()
    import uhd as module

    return module


@pytest.mark.parametrize("ours, theirs", [
    (RXMetadataErrorCode, "RXMetadataErrorCode"),
    (StreamMode, "StreamMode"),
    (TuneRequestPolicy, "TuneRequestPolicy"),
    (TXMetadataEventCode, "TXMetadataEventCode"),
])
def test_enums_have_uhds_names_and_values(uhd, ours, theirs):
    real = {name: int(value) for name, value in getattr(uhd.types, theirs).__members__.items()}
    assert {m.name: int(m) for m in ours} == real


def test_tune_request_maps_onto_uhds(uhd):
    mine = TuneRequest(3.4e9, 1e6)
    real = uhd.types.TuneRequest(3.4e9, 1e6)
    mapped = b200.to_uhd_tune_request(mine)
    for field in ("target_freq", "rf_freq", "dsp_freq"):
        assert getattr(mapped, field) == getattr(real, field), field
    assert mapped.rf_freq_policy == real.rf_freq_policy == uhd.types.TuneRequestPolicy.manual
    assert mapped.dsp_freq_policy == real.dsp_freq_policy
    plain = b200.to_uhd_tune_request(TuneRequest(2.4e9))
    assert plain.rf_freq_policy == uhd.types.TuneRequest(2.4e9).rf_freq_policy


def test_stream_args_and_cmd_map_onto_uhds(uhd):
    args = b200.to_uhd_stream_args(StreamArgs("sc16", "sc16", "spp=200"))
    assert (args.cpu_format, args.otw_format, list(args.channels)) == ("sc16", "sc16", [0])
    assert args.args.to_dict() == {"spp": "200"}
    cmd = StreamCMD(StreamMode.num_done, num_samps=1234, stream_now=False, time_spec=TimeSpec(2, 0.5))
    real = b200.to_uhd_stream_cmd(cmd)
    assert (real.num_samps, real.stream_now) == (1234, False)
    assert real.time_spec.get_real_secs() == 2.5


def test_metadata_and_time_round_trip_through_uhd_types(uhd):
    real_md = uhd.types.RXMetadata()
    mine = b200.from_uhd_rx_metadata(real_md)
    assert mine.error_code == RXMetadataErrorCode.none and mine.strerror() == real_md.strerror()
    ts = TimeSpec(7, 0.125)
    assert b200.from_uhd_time_spec(b200.to_uhd_time_spec(ts)) == ts
    assert b200.to_uhd_time_spec(ts).to_ticks(1e6) == ts.to_ticks(1e6) == 7_125_000
    tx = TXMetadata(has_time_spec=True, time_spec=TimeSpec(1.5), start_of_burst=True, end_of_burst=False)
    real_tx = b200.to_uhd_tx_metadata(tx)
    assert (real_tx.has_time_spec, real_tx.start_of_burst, real_tx.end_of_burst) == (True, True, False)
    assert real_tx.time_spec.get_real_secs() == 1.5
    with pytest.raises(vusrp.InputError, match="event code 0"):
        b200.from_uhd_async_metadata(uhd.types.TXAsyncMetadata())  # a default struct holds no event


def test_time_spec_matches_uhds_arithmetic(uhd):
    for secs in (0.0, 1.25, 123456.000001):
        real = uhd.types.TimeSpec(secs)
        mine = TimeSpec(secs)
        assert mine.get_full_secs() == real.get_full_secs()
        assert mine.get_frac_secs() == pytest.approx(real.get_frac_secs(), abs=1e-12)
        assert mine.to_ticks(2e6) == real.to_ticks(2e6)
    assert TimeSpec.from_ticks(1500, 1e3).get_real_secs() == uhd.types.TimeSpec.from_ticks(1500, 1e3).get_real_secs()


def test_opening_a_b200_without_hardware_is_device_not_found(uhd):
    with pytest.raises(vusrp.DeviceNotFound, match="no USRP matches") as info:
        vusrp.open("type=b200,serial=NOSUCHSERIAL")
    assert isinstance(info.value, LookupError)
    assert "No devices found" in str(info.value)


def test_numpy_abi_detection_agrees_with_numpy_in_a_fresh_interpreter(uhd):
    import subprocess
    import sys

    fresh = subprocess.run([sys.executable, "-c", "import uhd"], capture_output=True, text=True, timeout=60)
    numpy_says_incompatible = "compiled using NumPy 1.x" in fresh.stderr
    problem = b200.numpy_abi_problem()
    assert (problem is not None) == numpy_says_incompatible, (problem, fresh.stderr[-500:])
    if problem is None:
        b200.check_streaming()
        return
    with pytest.raises(vusrp.UHDCompatError, match=r"compiled against NumPy 1\.x") as info:
        b200.check_streaming()
    assert "Fix:" in str(info.value) and "numpy<2" in str(info.value)
    # a streamer request is refused before the bindings are touched (no hardware needed to see it)
    device = b200.B200USRP.__new__(b200.B200USRP)
    device._usrp = None
    for request in (device.get_rx_stream, device.get_tx_stream):
        with pytest.raises(vusrp.UHDCompatError):
            request(StreamArgs("fc32"))


def test_loading_uhd_through_vusrp_keeps_numpys_complaint_off_stderr(uhd):
    import subprocess
    import sys

    code = "import vusrp.b200 as b; b.load_uhd(); print(len(b._import_note))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "NumPy 1.x" not in proc.stderr


@pytest.mark.parametrize("image, numpy_version, bad", [
    (b"..numpy.core._multiarray_umath..", "2.1.0", True),  # built against 1.x headers, run on 2.x
    (b"..numpy._core._multiarray_umath..numpy.core._multiarray_umath..", "2.1.0", False),  # 2.x headers
    (b"..numpy.core._multiarray_umath..", "1.26.4", False),  # 1.x on 1.x
    (b"no numpy at all", "2.1.0", False),
])
def test_numpy_abi_detection_reads_the_binary(tmp_path, image, numpy_version, bad):
    library = tmp_path / "libpyuhd.so"
    library.write_bytes(b"\x7fELF" + image)
    problem = b200.numpy_abi_problem(library, numpy_version)
    assert (problem is not None) == bad
    if bad:
        assert str(library) in problem and numpy_version in problem
