"""type=b200 review 10: the in-process adapter's buffers, overflow count and value mapping, and the bridge's
long sends, keyword arguments, thread-safe stop, nested messages and missing-module interpreter.

The in-process adapter needs the real ``uhd`` with an ABI-compatible NumPy (Debian's ``/usr/bin/python3``
with NumPy 1.x), so those tests run a script there (with the fake ``MultiUSRP`` of
``tests/uhd_fake_device.py``, which counts a buffer's samples as UHD 4.3's bindings do). The bridge tests
run the real bridge process with the same fake. No hardware, no wall-clock assertions.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import zmq

import vusrp
from tests.test_vusrp_uhd_bridge import _fake, _gone  # the bridge tests' own helpers
from tests.peers import REQUIRE_PEERS
from vusrp import uhd_bridge
from vusrp import uhd_bridge_protocol as proto
from vusrp.types import (RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TuneRequest,
                         TuneRequestPolicy, TXMetadata)
from vusrp.uhd_bridge_values import encode_value

pytestmark = pytest.mark.uhd

FAKE = Path(__file__).with_name("uhd_fake_device.py")
ROOT = Path(vusrp.__file__).resolve().parent.parent  # the checkout under test (also for the other interpreter)


def _need(ok: bool, reason: str) -> None:
    if ok:
        return
    if REQUIRE_PEERS:
        pytest.fail(f"required (FOXHUNT_REQUIRE_PEERS=1) but missing: {reason}")
    pytest.skip(reason)


@functools.cache
def _bridge_python_ready() -> tuple[bool, str]:
    python = uhd_bridge.bridge_python()
    if not Path(python).exists():
        return False, f"the uhd bridge interpreter {python} is missing"
    proc = subprocess.run([python, "-I", "-c", "import uhd, numpy, zmq"], capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        return False, f"{python} cannot import uhd, numpy and zmq: {proc.stderr.strip()[-300:]}"
    return True, python


@functools.cache
def _inprocess_python_ready() -> tuple[bool, str]:
    """An interpreter where uhd streams in process (its NumPy matches the bindings): the bridge's."""
    ok, python = _bridge_python_ready()
    if not ok:
        return ok, python
    proc = subprocess.run([python, "-I", "-c", "import numpy; assert int(numpy.__version__.split('.')[0]) < 2, "
                           "numpy.__version__"], capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        return False, f"{python}'s NumPy is not 1.x (the uhd bindings' ABI): {proc.stderr.strip()[-300:]}"
    return True, python


@pytest.fixture
def bridge_python() -> str:
    ok, reason = _bridge_python_ready()
    _need(ok, reason)
    return reason


@pytest.fixture
def inprocess_python() -> str:
    ok, reason = _inprocess_python_ready()
    _need(ok, reason)
    return reason


_PREAMBLE = """
import importlib.util, json, sys
sys.path.insert(0, {root!r})
import numpy as np
import uhd
spec = importlib.util.spec_from_file_location("fake", {fake!r})
fake = importlib.util.module_from_spec(spec)
spec.loader.exec_module(fake)
uhd.types.RXMetadata = fake.RXMetadata  # the real struct with fields a Python streamer can set
uhd.usrp.MultiUSRP = fake.MultiUSRP
import vusrp
from vusrp import b200
assert vusrp.__file__.startswith({root!r}), vusrp.__file__
assert b200.numpy_abi_problem() is None
out = {{}}
"""


def _run_inprocess(python: str, body: str) -> dict:
    """Run *body* under *python* with the fake MultiUSRP in place of UHD's; return its ``out`` dict."""
    code = _PREAMBLE.format(root=str(ROOT), fake=str(FAKE)) + textwrap.dedent(body) + "\nprint(json.dumps(out))\n"
    proc = subprocess.run([python, "-I", "-c", code], capture_output=True, text=True, timeout=120, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


# 1. the in-process adapter hands UHD one element per sample, and checks the buffer ---------------------
def test_inprocess_sc16_buffers_move_every_sample(inprocess_python, tmp_path):
    dump = tmp_path / "tx.raw"
    out = _run_inprocess(inprocess_python, f"""
        saw = out["uhd_saw"] = []  # what the streamers' recv/send were handed

        class Spy:
            def __init__(self, streamer):
                self._s = streamer

            def __getattr__(self, name):
                return getattr(self._s, name)

            def recv(self, arr, md, timeout=0.1):
                saw.append(["recv", str(arr.dtype), list(arr.shape)])
                return self._s.recv(arr, md, timeout)

            def send(self, arr, md, timeout=0.1):
                saw.append(["send", str(arr.dtype), list(arr.shape)])
                return self._s.send(arr, md, timeout)

        class Fake(fake.MultiUSRP):
            def get_rx_stream(self, args):
                return Spy(super().get_rx_stream(args))

            def get_tx_stream(self, args):
                return Spy(super().get_tx_stream(args))

        uhd.usrp.MultiUSRP = Fake
        dev = vusrp.open("type=b200,bridge=0,fake_tx_dump={dump}")
        out["device"] = type(dev).__name__
        rx = dev.get_rx_stream(vusrp.StreamArgs("sc16", "sc16"))
        rx.issue_stream_cmd(vusrp.StreamCMD(vusrp.StreamMode.start_cont))
        md = vusrp.RXMetadata()
        buf = np.zeros((3000, 2), np.int16)
        out["rx_n"] = rx.recv(buf, md, 0.1)
        k = np.arange(3000)
        out["rx_ok"] = bool((buf[:, 0] == k % 32768).all() and (buf[:, 1] == -(k % 32768)).all())
        out["rx_next"] = rx.recv(buf[:10], md, 0.1)
        out["rx_next_tick"] = md.time_spec.to_ticks(1e6)
        tx = dev.get_tx_stream(vusrp.StreamArgs("sc16", "sc16"))
        pairs = np.stack([np.arange(2500), -np.arange(2500)], axis=1).astype(np.int16)
        out["tx_n"] = tx.send(pairs, vusrp.TXMetadata(start_of_burst=True, end_of_burst=True), 0.1)
    """)
    assert out["device"] == "B200USRP"
    # UHD 4.3's bindings take a 2-D array as (channels, samples): one uint32 element per sc16 sample instead
    assert out["uhd_saw"] == [["recv", "uint32", [3000]], ["recv", "uint32", [10]], ["send", "uint32", [2500]]]
    assert (out["rx_n"], out["rx_ok"]) == (3000, True)  # not shape[1] == 2 samples
    assert (out["rx_next"], out["rx_next_tick"]) == (10, 3000)
    assert out["tx_n"] == 2500
    sent = np.fromfile(dump, np.int16).reshape(-1, 2)
    np.testing.assert_array_equal(sent, np.stack([np.arange(2500), -np.arange(2500)], axis=1))


def test_inprocess_buffers_are_checked_before_uhd_sees_them(inprocess_python):
    out = _run_inprocess(inprocess_python, """
        dev = vusrp.open("type=b200,bridge=0")
        rx = dev.get_rx_stream(vusrp.StreamArgs("sc16", "sc16"))
        rx32 = dev.get_rx_stream(vusrp.StreamArgs("fc32"))
        tx32 = dev.get_tx_stream(vusrp.StreamArgs("fc32"))
        for s in (rx, rx32):
            s.issue_stream_cmd(vusrp.StreamCMD(vusrp.StreamMode.start_cont))
        md = vusrp.RXMetadata()
        big = np.zeros(400, np.complex64)
        out["strided_n"] = rx32.recv(big[::2], md, 0.1)  # UHD itself would fill a copy of it
        k = np.arange(200)
        out["strided_ok"] = bool((big[::2] == (k - 1j * k).astype(np.complex64)).all() and not big[1::2].any())
        for name, call in (("rx_c128", lambda: rx32.recv(np.zeros(100, np.complex128), md, 0.1)),
                           ("rx_int16_for_fc32", lambda: rx32.recv(np.zeros((100, 2), np.int16), md, 0.1)),
                           ("rx_flat_int16", lambda: rx.recv(np.zeros(100, np.int16), md, 0.1)),
                           ("tx_c128", lambda: tx32.send(np.zeros(10, np.complex128), vusrp.TXMetadata(), 0.1))):
            try:
                call()
                out[name] = "accepted"
            except vusrp.InputError:
                out[name] = "InputError"
            except Exception as exc:  # what UHD (the fake) made of it
                out[name] = type(exc).__name__
    """)
    assert (out["strided_n"], out["strided_ok"]) == (200, True)
    assert {k: out[k] for k in ("rx_c128", "rx_int16_for_fc32", "rx_flat_int16", "tx_c128")} == dict.fromkeys(
        ("rx_c128", "rx_int16_for_fc32", "rx_flat_int16", "tx_c128"), "InputError")


# 2. lost_samples in process, and TimeSpec through the generic pass-through -----------------------------
@pytest.mark.parametrize("cpu_format", ["fc32", "sc16"])
def test_inprocess_overflow_reports_lost_samples_like_the_bridge(inprocess_python, cpu_format):
    out = _run_inprocess(inprocess_python, f"""
        dev = vusrp.open("type=b200,bridge=0,fake_overflow_at=100,fake_lost=50")
        dev.set_rx_rate(2e6)
        st = dev.get_rx_stream(vusrp.StreamArgs({cpu_format!r}))
        st.issue_stream_cmd(vusrp.StreamCMD(vusrp.StreamMode.start_cont))
        md = vusrp.RXMetadata()
        make = (lambda n: np.zeros(n, np.complex64)) if {cpu_format!r} == "fc32" else (
            lambda n: np.zeros((n, 2), np.int16))
        seen = []
        for size in (100, 100, 30, 30, 30, 30, 30):
            buf = make(size)
            n = st.recv(buf, md, 0.1)
            first = (int(buf[0].real) if {cpu_format!r} == "fc32" else int(buf[0, 0])) if n else None
            seen.append([n, md.error_code.name, md.lost_samples, md.time_spec.to_ticks(2e6) if n else None, first])
        out["seen"] = seen
    """)
    assert out["seen"] == [
        [100, "none", 0, 0, 0],
        [0, "overflow", 50, None, None],  # counted from the next good sample's time, as the bridge does
        [30, "none", 0, 150, 150],  # the held samples, split to fit the smaller buffer
        [30, "none", 0, 180, 180],
        [30, "none", 0, 210, 210],
        [10, "none", 0, 240, 240],
        [30, "none", 0, 250, 250],
    ]


def test_inprocess_pass_through_maps_time_specs_and_takes_keywords(inprocess_python):
    out = _run_inprocess(inprocess_python, """
        class Fake(fake.MultiUSRP):
            def get_time_last_pps(self, mboard=0):
                return uhd.types.TimeSpec(3, 0.5)

            def set_time_next_pps(self, ts, mboard=0):
                fake._check(ts, uhd.types.TimeSpec, "the time")
                self.next_pps = ts

            def get_times(self):
                return [uhd.types.TimeSpec(1.0), uhd.types.TimeSpec(2, 0.25)]

        uhd.usrp.MultiUSRP = Fake
        dev = vusrp.open("type=b200,bridge=0")
        pps = dev.get_time_last_pps()
        out["pps"] = [type(pps).__module__, pps.get_full_secs(), pps.get_frac_secs()]
        dev.set_time_next_pps(vusrp.TimeSpec(4, 0.125), mboard=0)
        out["next_pps"] = dev._usrp.next_pps.get_real_secs()
        out["times"] = [t.get_real_secs() for t in dev.get_times() if isinstance(t, vusrp.TimeSpec)]
        dev.set_rx_rate(2e6, chan=0)
        out["rate"] = dev.get_rx_rate(chan=0)
    """)
    assert out["pps"] == ["vusrp.types", 3, 0.5]
    assert out["next_pps"] == 4.125
    assert out["times"] == [1.0, 2.25]
    assert out["rate"] == 2e6


def test_inprocess_streamers_report_their_channels(inprocess_python):
    out = _run_inprocess(inprocess_python, """
        dev = vusrp.open("type=b200,bridge=0")
        out["rx"] = dev.get_rx_stream(vusrp.StreamArgs("fc32")).get_num_channels()
        out["tx"] = dev.get_tx_stream(vusrp.StreamArgs("fc32")).get_num_channels()
    """)
    assert (out["rx"], out["tx"]) == (1, 1)


# the bridge ---------------------------------------------------------------------------------------------
# 3. a send over one message's limit is still one burst
@pytest.mark.parametrize("cpu_format", ["fc32", "sc16"])
def test_bridge_send_over_the_message_limit_is_one_burst(bridge_python, tmp_path, monkeypatch, cpu_format):
    monkeypatch.setattr(proto, "MAX_SAMPLES_PER_CALL", 1000)  # the client's split point (the bridge keeps its own)
    dump = tmp_path / "tx.raw"
    rng = np.random.default_rng(10)
    if cpu_format == "fc32":
        samples = (rng.standard_normal(2500) + 1j * rng.standard_normal(2500)).astype(np.complex64)
    else:
        samples = rng.integers(-30000, 30000, (2500, 2)).astype(np.int16)
    with _fake(fake_tx_dump=str(dump)) as device:
        streamer = device.get_tx_stream(StreamArgs(cpu_format, "sc16"))
        md = TXMetadata(has_time_spec=True, time_spec=TimeSpec(1, 0.25), start_of_burst=True, end_of_burst=True)
        assert streamer.send(samples, md, 0.5) == 2500
        assert streamer.send(samples[:0], TXMetadata(end_of_burst=True), 0.5) == 0  # an empty EOB still goes
    sent = [json.loads(line) for line in Path(f"{dump}.json").read_text().splitlines()]
    assert sent == [{"n": 1000, "sob": True, "eob": False, "has_time_spec": True, "time": 1.25},
                    {"n": 1000, "sob": False, "eob": False, "has_time_spec": False, "time": 0.0},
                    {"n": 500, "sob": False, "eob": True, "has_time_spec": False, "time": 0.0},
                    {"n": 0, "sob": False, "eob": True, "has_time_spec": False, "time": 0.0}]
    np.testing.assert_array_equal(np.fromfile(dump, samples.dtype).reshape(samples.shape), samples)


# 4. keyword arguments through the bridge's pass-through
def test_bridge_pass_through_takes_keyword_arguments(bridge_python):
    with _fake() as device:
        device.set_rx_rate(2e6, chan=0)
        assert device.get_rx_rate(chan=0) == 2e6
        device.set_rx_antenna(antenna="TX/RX", chan=0)
        assert device.get_rx_antenna(chan=0) == "TX/RX"
        device.set_time_now(time_spec=TimeSpec(5, 0.5), mboard=0)
        assert device.get_time_now(mboard=0) == TimeSpec(5, 0.5)
        with pytest.raises(vusrp.ConfigError, match="TypeError"):
            device.get_rx_rate(nosuch=1)


# 5. a bridge stopped for a timeout: every thread using it gets UHDCompatError, never a ZMQError
def test_a_bridge_stopped_for_a_timeout_fails_other_threads_with_uhd_compat_error(bridge_python):
    device = _fake(bridge_timeout="1")
    pid = device.bridge_pid
    seen: dict[str, BaseException | None] = {}
    try:
        streamer = device.get_rx_stream(StreamArgs("fc32"))
        link = streamer._link
        os.kill(pid, signal.SIGSTOP)  # the bridge stops answering anything

        def rx() -> None:
            try:
                streamer.recv(np.zeros(100, np.complex64), RXMetadata(), 30.0)  # waits up to 31 s
                seen["rx"] = None
            except BaseException as exc:  # noqa: BLE001 - the test looks at it
                seen["rx"] = exc

        thread = threading.Thread(target=rx, daemon=True)
        thread.start()
        deadline = time.monotonic() + 30
        while link.lock.acquire(blocking=False):  # until the RX thread is inside its call
            link.lock.release()
            assert time.monotonic() < deadline, "the RX thread never started its call"
            time.sleep(0.01)
        with pytest.raises(vusrp.UHDCompatError, match="did not answer"):
            device.get_rx_rate()  # times out after bridge_timeout=1: the bridge is stopped
        thread.join(60)
        assert not thread.is_alive()
        assert isinstance(seen["rx"], vusrp.UHDCompatError), repr(seen["rx"])
        assert not isinstance(seen["rx"], zmq.ZMQError)
        assert "closed" in str(seen["rx"])
        assert _gone(pid)
    finally:
        if not _gone(pid, 0.1):
            os.kill(pid, signal.SIGKILL)
        device.close()


class _BrokenSocket:
    """Stands for a socket ZeroMQ refuses (closed under the caller, a context being terminated)."""

    def poll(self, *args, **kwargs):
        raise zmq.ZMQError(zmq.ENOTSOCK)

    send_multipart = recv_multipart = poll


def test_a_zmq_error_in_a_link_call_is_uhd_compat_error(bridge_python):
    with _fake() as device:
        link = device._process.control
        real, link.sock = link.sock, _BrokenSocket()
        try:
            with pytest.raises(vusrp.UHDCompatError, match="control call") as info:
                device.get_rx_rate()
            assert isinstance(info.value.__cause__ or info.value.__context__, zmq.ZMQError)
        finally:
            link.sock = real
        assert device.get_rx_rate() == 1e6  # the link itself is fine again


def test_close_still_asks_the_bridge_to_exit(bridge_python):
    device = _fake()
    popen = device._process._state.popen
    device.get_rx_stream(StreamArgs("fc32"))
    device.close()
    assert popen.returncode == 0  # it honoured "exit" (not terminated)


# 6. a deeply nested control part is a ValueError, and the bridge lives on
def test_deeply_nested_json_is_a_value_error():
    head = b"[" * 60000
    assert len(head) <= proto.MAX_CONTROL_BYTES
    with pytest.raises(ValueError, match="nested too deeply"):
        proto.decode_message([head])
    with pytest.raises(ValueError):
        proto.decode_message([b"{\"a\":" * 30000])


def test_a_deeply_nested_message_does_not_kill_the_bridge(bridge_python):
    with _fake(bridge_timeout="3") as device:
        streamer = device.get_rx_stream(StreamArgs("fc32"))
        streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        for link in (streamer._link, device._process.control):
            with link.lock:
                link.sock.send_multipart([b"[" * 60000])  # answered with an error reply (id null), skipped below
        md = RXMetadata()
        assert streamer.recv(np.zeros(100, np.complex64), md, 0.5) == 100
        assert md.error_code == RXMetadataErrorCode.none
        assert device.get_rx_rate() == 1e6


# minor: an interpreter without uhd/numpy is DeviceNotFound, as vusrp.open promises
def test_a_bridge_interpreter_without_the_uhd_module_is_device_not_found(bridge_python, tmp_path):
    python = tmp_path / "python3"
    python.write_text(f"#!/bin/sh\nexec {bridge_python} -S \"$@\"\n")  # -S: no site-packages, so no numpy or uhd
    python.chmod(0o755)
    with pytest.raises(vusrp.DeviceNotFound, match="cannot import") as info:
        vusrp.open(f"type=b200,python={python}")
    assert str(python) in str(info.value) and "numpy" in str(info.value)


# minor: a TuneRequest with plain-int policies crosses the bridge
def test_tune_request_policies_may_be_plain_ints():
    request = TuneRequest(1e9, rf_freq_policy=int(TuneRequestPolicy.manual),
                          dsp_freq_policy=int(TuneRequestPolicy.none), rf_freq=1.001e9)
    value = encode_value(request)
    assert (value["rf_freq_policy"], value["dsp_freq_policy"]) == ("manual", "none")
    with pytest.raises(vusrp.ConfigError, match="TuneRequestPolicy"):
        encode_value(TuneRequest(1e9, rf_freq_policy=99))
