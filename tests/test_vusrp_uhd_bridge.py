"""type=b200 through the UHD bridge process: Debian's python3 with the real uhd, no hardware.

Streaming is checked end to end with the bridge's test hook: a MultiUSRP-shaped fake built
on the real uhd types (``tests/uhd_fake_device.py``), run inside the real bridge
process. Streaming from real hardware is not verified here (no USRP attached).
"""

from __future__ import annotations

import functools
import gc
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

import vusrp
from tests.peers import REQUIRE_PEERS
from vusrp import b200, uhd_bridge
from vusrp.args import parse_args
from vusrp.types import (RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TuneRequest,
                         TuneRequestPolicy, TXAsyncMetadata, TXMetadata, TXMetadataEventCode)

pytestmark = pytest.mark.uhd

FAKE = Path(__file__).with_name("uhd_fake_device.py")


@functools.cache
def _bridge_python_ready() -> tuple[bool, str]:
    python = uhd_bridge.bridge_python()
    if not Path(python).exists():
        return False, f"{python} not found"
    proc = subprocess.run([python, "-I", "-c", "import uhd, numpy, zmq"], capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        return False, f"{python} cannot import uhd, numpy and zmq: {proc.stderr.strip()[-300:]}"
    return True, python


@pytest.fixture(scope="module", autouse=True)
def need_bridge_python():
    ok, reason = _bridge_python_ready()
    if not ok:
        if REQUIRE_PEERS:
            pytest.fail(f"the uhd bridge interpreter is required (FOXHUNT_REQUIRE_PEERS=1) but missing: {reason}")
        pytest.skip(f"the uhd bridge interpreter is missing: {reason}")


def _bridges() -> list[psutil.Process]:
    """This process's live bridge children."""
    out = []
    for child in psutil.Process().children(recursive=True):
        try:
            if child.status() != psutil.STATUS_ZOMBIE and any("uhd_bridge_server" in a for a in child.cmdline()):
                out.append(child)
        except psutil.NoSuchProcess:
            continue
    return out


@pytest.fixture(scope="module", autouse=True)
def no_leaked_bridges():  # module scope: torn down after the shared `process` bridge is closed
    yield
    gc.collect()
    leaked = _bridges()
    for proc in leaked:
        proc.kill()
        proc.wait(10)
    assert not leaked, f"bridge processes left running: {[p.pid for p in leaked]}"


def _gone(pid: int, wait_s: float = 20.0) -> bool:
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


def _fake(extra: str = "", **options: str):
    args = ",".join(["type=b200", "bridge=1", f"device_module={FAKE}", *(f"{k}={v}" for k, v in options.items())])
    return vusrp.open(args + extra)


@pytest.fixture(scope="module")
def process():
    bridge = uhd_bridge.BridgeProcess(uhd_bridge.bridge_python())
    yield bridge
    bridge.close()


# the process and the real uhd -------------------------------------------------------------
def test_the_bridge_runs_the_real_uhd_under_numpy_1_and_is_reaped_on_close():
    bridge = uhd_bridge.BridgeProcess(uhd_bridge.bridge_python())
    pid = bridge.pid
    assert int(bridge.hello["numpy"].split(".")[0]) < 2  # the uhd bindings' own NumPy ABI
    assert {"set_rx_freq", "get_rx_stream", "set_time_now"} <= set(bridge.hello["methods"])  # real MultiUSRP
    assert psutil.Process(pid).cmdline()[0] == uhd_bridge.bridge_python()
    bridge.close()
    assert _gone(pid)
    with pytest.raises(vusrp.UHDCompatError, match="closed"):
        bridge.mirror("rx_metadata", None)


@pytest.mark.parametrize("extra", [",bridge=1", ",python=/usr/bin/python3", ""])
def test_opening_a_b200_through_the_bridge_without_hardware_is_uhds_device_not_found(extra):
    if extra == "" and not b200.use_bridge(parse_args("type=b200")):
        pytest.skip("uhd streams in this interpreter: bridge=auto stays in process")
    with pytest.raises(vusrp.DeviceNotFound, match="no USRP matches") as info:
        vusrp.open("type=b200,serial=NOSUCHSERIAL" + extra)
    assert "No devices found" in str(info.value)
    assert "python=" not in str(info.value) and "bridge=" not in str(info.value)  # vusrp's keys stay out of UHD


def test_the_bridge_is_used_where_uhd_has_the_numpy_abi_problem():
    try:
        problem = b200.numpy_abi_problem()
    except vusrp.DeviceNotFound:
        problem = "no uhd here"
    assert b200.use_bridge(parse_args("type=b200")) == (problem is not None)
    assert b200.use_bridge(parse_args("type=b200,bridge=1"))
    assert not b200.use_bridge(parse_args("type=b200,bridge=0,python=/usr/bin/python3"))
    with pytest.raises(vusrp.ConfigError, match="bridge="):
        b200.use_bridge(parse_args("type=b200,bridge=maybe"))


def test_a_missing_interpreter_is_a_clear_device_not_found():
    with pytest.raises(vusrp.DeviceNotFound, match="/nonexistent/python3.*not an executable"):
        vusrp.open("type=b200,python=/nonexistent/python3")


def test_the_environment_variable_chooses_the_interpreter(monkeypatch):
    monkeypatch.setenv(uhd_bridge.PYTHON_ENV, "/nonexistent/envpython")
    assert uhd_bridge.bridge_python() == "/nonexistent/envpython"
    assert uhd_bridge.bridge_python(parse_args("type=b200,python=/usr/bin/python3")) == "/usr/bin/python3"


# the control protocol against the real uhd types ----------------------------------------------
def test_enums_in_the_bridge_are_ours(process):
    real = process.mirror("enums", ["RXMetadataErrorCode", "StreamMode", "TuneRequestPolicy", "TXMetadataEventCode"])
    for ours in (RXMetadataErrorCode, StreamMode, TuneRequestPolicy, TXMetadataEventCode):
        assert real[ours.__name__] == {m.name: int(m) for m in ours}


@pytest.mark.parametrize("ts", [TimeSpec(0.0), TimeSpec(7, 0.125), TimeSpec(123456.000001), TimeSpec(-1.5)])
def test_time_spec_round_trips_through_uhds(process, ts):
    back = uhd_bridge.decode_value(process.mirror("time_spec", uhd_bridge.encode_value(ts)))
    assert back == ts


@pytest.mark.parametrize("request_", [TuneRequest(3.4e9), TuneRequest(3.4e9, 1e6), TuneRequest(
    2.4e9, rf_freq_policy=TuneRequestPolicy.manual, dsp_freq_policy=TuneRequestPolicy.none, rf_freq=2.401e9,
    dsp_freq=-1e6, args="mode_n=integer")])
def test_tune_request_round_trips_through_uhds(process, request_):
    back = uhd_bridge.decode_value(process.mirror("tune_request", uhd_bridge.encode_value(request_)))
    fields = ("target_freq", "rf_freq_policy", "dsp_freq_policy", "rf_freq", "dsp_freq", "args")  # UHD's, not lo_off
    assert [getattr(back, f) for f in fields] == [getattr(request_, f) for f in fields]


def test_tune_result_stream_args_and_tx_metadata_round_trip_through_uhds(process):
    result = vusrp.TuneResult(3.4e9, 3.4e9, 3.39999e9, 1e4, 9999.5)
    assert uhd_bridge.decode_value(process.mirror("tune_result", uhd_bridge.encode_value(result))) == result
    for args in (StreamArgs("fc32", "sc16"), StreamArgs("sc16", "sc8", "spp=200")):
        back = process.mirror("stream_args", uhd_bridge.encode_value(args))
        assert StreamArgs(**back) == args
    tx = TXMetadata(has_time_spec=True, time_spec=TimeSpec(1, 0.5), start_of_burst=True, end_of_burst=False)
    back = process.mirror("tx_metadata", uhd_bridge.encode_value(tx))
    assert TXMetadata(**{**back, "time_spec": uhd_bridge.decode_value(back["time_spec"])}) == tx


@pytest.mark.parametrize("mode", list(StreamMode))
def test_stream_cmd_round_trips_through_uhds(process, mode):
    cmd = StreamCMD(mode, num_samps=1234, stream_now=False, time_spec=TimeSpec(2, 0.25))
    assert uhd_bridge.decode_value(process.mirror("stream_cmd", uhd_bridge.encode_value(cmd))) == cmd


def test_a_fresh_rx_metadata_from_uhd_reads_as_ours(process):
    real = process.mirror("rx_metadata", None)
    mine = uhd_bridge.decode_rx_metadata(real, RXMetadata(error_code=RXMetadataErrorCode.late))
    assert mine == RXMetadata() and mine.strerror() == real["strerror"]
    with pytest.raises(vusrp.InputError, match="0x3 is not"):
        uhd_bridge.decode_rx_metadata({**real, "error_code": 3}, RXMetadata())


def test_bad_requests_come_back_named(process):
    with pytest.raises(vusrp.ConfigError, match="nothing to mirror for 'bogus'"):
        process.mirror("bogus", None)
    with pytest.raises(vusrp.ConfigError, match="mirror tune_request: KeyError"):
        process.mirror("tune_request", {"target_freq": 1e9})


# streaming through the bridge, with the fake device ---------------------------------------------
@pytest.mark.parametrize("cpu_format", ["fc32", "sc16"])
def test_rx_samples_timestamps_and_overflow_come_through_the_bridge(cpu_format):
    rate_hz, overflow_at, lost = 2e6, 5000, 777
    with _fake(fake_overflow_at=str(overflow_at), fake_lost=str(lost)) as device:
        assert isinstance(device, uhd_bridge.BridgeUSRP)
        device.set_rx_rate(rate_hz)
        streamer = device.get_rx_stream(StreamArgs(cpu_format, "sc16"))
        assert streamer.get_max_num_samps() == 2040
        md = RXMetadata()
        streamer.recv(np.zeros(10, np.complex64) if cpu_format == "fc32" else np.zeros((10, 2), np.int16), md, 0.05)
        assert md.error_code == RXMetadataErrorCode.timeout  # not streaming yet
        streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        buffer = np.zeros(3000, np.complex64) if cpu_format == "fc32" else np.zeros((3000, 2), np.int16)
        got, times, codes = [], [], []
        while sum(len(g) for g in got) < 8000:
            n = streamer.recv(buffer, md, 0.1)
            codes.append(md.error_code)
            if md.error_code == RXMetadataErrorCode.overflow:
                assert (n, md.lost_samples) == (0, lost)  # counted from the next good sample's time
            if n:
                times.append(md.time_spec)
                got.append(buffer[:n].copy())
        samples = np.concatenate(got)
        assert codes.count(RXMetadataErrorCode.overflow) == 1
        k = np.concatenate([np.arange(overflow_at), np.arange(overflow_at + lost, overflow_at + lost + 8000)])
        k = k[:samples.shape[0]]
        if cpu_format == "fc32":
            np.testing.assert_array_equal(samples, (k - 1j * k).astype(np.complex64))
        else:
            np.testing.assert_array_equal(samples, np.stack([k % 32768, -(k % 32768)], axis=1).astype(np.int16))
        firsts = np.cumsum([0] + [len(g) for g in got[:-1]])
        assert [t.to_ticks(rate_hz) for t in times] == [int(k[i]) for i in firsts]  # the next good sample's time
        assert times[0] == TimeSpec(0.0)


def test_every_rx_error_code_comes_through_the_bridge():
    codes = [c for c in RXMetadataErrorCode if c != RXMetadataErrorCode.none]
    with _fake(fake_codes=":".join(c.name for c in codes)) as device:
        streamer = device.get_rx_stream(StreamArgs("fc32"))
        streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        md, seen = RXMetadata(), []
        for _ in codes:
            assert streamer.recv(np.zeros(100, np.complex64), md, 0.1) == 0
            seen.append(md.error_code)
        assert seen == codes
        assert streamer.recv(np.zeros(100, np.complex64), md, 0.1) == 100
        assert md.error_code == RXMetadataErrorCode.none and md.start_of_burst and md.has_time_spec


def test_tx_samples_metadata_and_async_events_go_through_the_bridge(tmp_path):
    dump = tmp_path / "tx.raw"
    rng = np.random.default_rng(5)
    bursts = [(rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64) for n in (1000, 2500)]
    with _fake(fake_tx_dump=str(dump)) as device:
        streamer = device.get_tx_stream(StreamArgs("fc32", "sc16"))
        async_md = TXAsyncMetadata()
        assert not streamer.recv_async_msg(async_md, 0.01)
        first = TXMetadata(has_time_spec=True, time_spec=TimeSpec(1, 0.25), start_of_burst=True)
        assert streamer.send(bursts[0], first, 0.1) == 1000
        assert streamer.send(bursts[1], TXMetadata(end_of_burst=True), 0.1) == 2500
        assert streamer.recv_async_msg(async_md, 0.1)
        assert async_md.event_code == TXMetadataEventCode.burst_ack
        with pytest.raises(vusrp.InputError, match="complex64"):
            streamer.send(np.zeros(4, np.complex128), TXMetadata())
    np.testing.assert_array_equal(np.fromfile(dump, np.complex64), np.concatenate(bursts))
    sent = [json.loads(line) for line in Path(f"{dump}.json").read_text().splitlines()]
    assert sent == [{"n": 1000, "sob": True, "eob": False, "has_time_spec": True, "time": 1.25},
                    {"n": 2500, "sob": False, "eob": True, "has_time_spec": False, "time": 0.0}]


def test_commands_map_onto_the_devices_methods():
    with _fake() as device:
        device.set_rx_rate(2e6)
        assert device.get_rx_rate() == 2e6
        result = device.set_rx_freq(TuneRequest(3.4e9, 1e6))
        assert result.target_rf_freq == 3.401e9 and result.actual_dsp_freq == pytest.approx(1e6)
        assert device.set_tx_freq(3.3e9).actual_rf_freq == 3.3e9 and device.get_tx_freq() == 3.3e9
        device.set_rx_gain(30.0)
        assert device.get_rx_gain() == 30.0
        gains = device.get_rx_gain_range()
        assert (gains.start(), gains.stop(), gains.step(), gains.clip(80.0)) == (0.0, 76.0, 1.0, 76.0)
        device.set_rx_antenna("TX/RX")
        assert device.get_rx_antenna() == "TX/RX" and device.get_rx_antennas() == ["TX/RX", "RX2"]
        with pytest.raises(vusrp.UHDCompatError, match="set_rx_antenna: RuntimeError: fake MultiUSRP: no RX"):
            device.set_rx_antenna("nowhere")
        device.set_time_now(TimeSpec(12, 0.5))
        assert device.get_time_now() == TimeSpec(12, 0.5)
        sensor = device.get_mboard_sensor("ref_locked")
        assert sensor.to_bool() and sensor.unit == "locked"
        device.issue_stream_cmd(StreamCMD(StreamMode.num_done, 100))
        assert device.get_mboard_name() == "B205mini (fake)"
        with pytest.raises(AttributeError):
            device.set_rx_frobnicator(1)


# failures: a dead or stuck bridge, collection, a parent that dies ---------------------------------
def test_a_bridge_killed_mid_call_is_a_clear_error():
    device = _fake()
    pid = device.bridge_pid
    killer = threading.Timer(0.5, os.kill, (pid, signal.SIGKILL))
    killer.start()
    try:
        with pytest.raises(vusrp.UHDCompatError, match=f"pid {pid}.*exited with status -9"):
            device.set_user_register(60)
        with pytest.raises(vusrp.UHDCompatError, match="exited with status -9"):
            device.get_rx_rate()
    finally:
        killer.join()
        device.close()
    assert _gone(pid)


def test_a_stuck_bridge_is_stopped_after_bridge_timeout():
    device = _fake(bridge_timeout="1")
    pid = device.bridge_pid
    with pytest.raises(vusrp.UHDCompatError, match="did not answer .*set_rx_rate|did not answer .*call"):
        device.set_user_register(60)
    assert _gone(pid)
    with pytest.raises(vusrp.UHDCompatError, match="closed"):
        device.get_rx_rate()


def test_a_slow_start_is_not_a_stuck_request(tmp_path):
    """The bridge's start (interpreter, uhd, here a device module that takes 2 s to import) may
    outlast a short bridge_timeout: the wait for its hello is START_TIMEOUT_S at least."""
    slow = tmp_path / "slow_device.py"
    slow.write_text(f"import time\ntime.sleep(2.0)\nexec(open({str(FAKE)!r}).read())\n")
    device = vusrp.open(f"type=b200,bridge=1,device_module={slow},bridge_timeout=1")
    try:
        assert device.get_rx_rate() > 0
    finally:
        device.close()


def test_a_dropped_device_reaps_its_bridge():
    device = _fake()
    streamer = device.get_rx_stream(StreamArgs("fc32"))
    pid = device.bridge_pid
    del device
    gc.collect()
    assert not _gone(pid, 0.2)  # the streamer still uses the radio
    del streamer
    gc.collect()
    assert _gone(pid)


def test_the_bridge_exits_when_its_parent_dies_without_cleaning_up():
    code = textwrap.dedent(f"""
        import os, vusrp
        device = vusrp.open("type=b200,bridge=1,device_module={FAKE}")
        print(device.bridge_pid, device._process._state.tmpdir, flush=True)
        os._exit(0)  # no finalizers, no atexit
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    pid, private_dir = proc.stdout.split()
    assert _gone(int(pid))
    deadline = time.monotonic() + 10
    while Path(private_dir).exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not Path(private_dir).exists()  # the bridge removed its dead parent's socket directory


def test_foxhunt_rx_and_tx_on_a_missing_b200_exit_2_with_device_not_found(capsys):
    from search.radio_cli import rx_main, tx_main

    assert rx_main(["--device", "type=b200,serial=NOSUCHSERIAL", "--seconds", "0.1"]) == 2
    assert "No devices found" in capsys.readouterr().err
    assert tx_main(["--device", "type=b200,serial=NOSUCHSERIAL", "--seconds", "0.1"]) == 2
    assert "No devices found" in capsys.readouterr().err


def test_samples_held_after_an_overflow_fit_a_smaller_next_buffer():
    with _fake(fake_overflow_at="100", fake_lost="50") as device:
        streamer = device.get_rx_stream(StreamArgs("fc32"))
        streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        md = RXMetadata()
        assert streamer.recv(np.zeros(100, np.complex64), md, 0.1) == 100
        assert streamer.recv(np.zeros(100, np.complex64), md, 0.1) == 0  # the overflow; 100 samples now held
        assert (md.error_code, md.lost_samples) == (RXMetadataErrorCode.overflow, 50)
        small = np.zeros(30, np.complex64)
        starts = []
        counts = []
        for _ in range(5):
            counts.append(streamer.recv(small, md, 0.1))
            starts.append(md.time_spec.to_ticks(1e6))
            assert small[0] == np.complex64(starts[-1] - 1j * starts[-1])
        assert counts == [30, 30, 30, 10, 30]  # the held 100, then fresh samples
        assert starts == [150, 180, 210, 240, 250]
