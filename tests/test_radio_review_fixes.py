"""Review fixes of ``foxhunt tx``/``rx`` on devices and of the virtual USRP layer.

Each test reproduces one reviewed defect: a lockstep send that blocked for ever once its
receiver had gone, a restarted sender that never got credit, the RX gain not coerced as the
device coerces it, logs lost on SIGTERM, tracebacks and wrong exit statuses for bad
arguments, world-readable CURVE secret keys, and the ``python -m vusrp`` checks.
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import vusrp
from vusrp import EndpointOptions, StreamReceiver, StreamSender
from vusrp.args import parse_args
from vusrp.cli import main as vusrp_main
from vusrp.device import MetaRange
from vusrp.errors import ConfigError
from vusrp.security import create_keys

FOXHUNT = [sys.executable, "-m", "search"]
EXPECTED_POWER_DB = 37.8  # the sounder's default waveform at the reference gain (tests/test_vusrp_radio_cli.py)


def _tx(argv):
    from search.radio_cli import tx_main

    return tx_main(argv)


def _rx(argv):
    from search.radio_cli import rx_main

    return rx_main(argv)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 0.3 s SigMF recording of the default sounder waveform (``foxhunt tx`` into ``type=file``)."""
    base = tmp_path_factory.mktemp("rec") / "pn"
    assert _tx(["--device", f"type=file,path={base}", "--seconds", "0.3"]) == 0
    return base


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory):
    """A 3 s recording: read with ``clock=realtime`` it lasts 3 s, long enough to signal ``foxhunt rx``."""
    base = tmp_path_factory.mktemp("rec") / "pn_long"
    assert _tx(["--device", f"type=file,path={base}", "--seconds", "3"]) == 0
    return base


def _json_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


# --- 1. a lockstep send honours its timeout once the receiver has gone ---------------------------------
@pytest.mark.timeout(30)
def test_a_lockstep_send_gives_up_at_its_timeout_when_the_receiver_has_gone(free_port):
    addr = f"tcp://127.0.0.1:{free_port}"
    tx = StreamSender(addr, EndpointOptions(bind=True, linger_ms=0), rate_hz=2e6)
    rx = StreamReceiver(addr, EndpointOptions(bind=False))
    try:
        rx.start()  # a whole window of credit: the sender never waits for credit below
        assert tx.wait_credit(5.0) == rx.window
        rx.close()
        time.sleep(0.3)  # the disconnection reaches the sender
        start = time.monotonic()
        sent = tx.send(np.zeros(1 << 20, np.complex64), timeout_s=1.0)  # blocked for ever before
        took = time.monotonic() - start
    finally:
        rx.close()
        tx.close(0)
    assert sent < 1 << 20
    # it waited for its timeout before giving up (a lower bound cannot flake: a slow machine only
    # waits longer); that it gives up at all, where it blocked for ever, the test's timeout checks
    assert took >= 0.9


@pytest.mark.timeout(60)
def test_foxhunt_tx_gives_up_when_its_receiver_stops_reading(free_port, capsys):
    """``foxhunt rx ... | head -2``: the receiver goes with credit granted; tx must not hang."""
    addr = f"tcp://127.0.0.1:{free_port}"
    frames = []

    def receive_a_little():
        rx = StreamReceiver(addr, EndpointOptions(bind=False))
        try:
            while len(frames) < 3:
                got = rx.recv_frame(20.0)
                if got is None:
                    return
                frames.append(got[1].shape[0])
        finally:
            rx.close()

    reader = threading.Thread(target=receive_a_little, daemon=True)
    reader.start()
    # 30 s to send: it gives up (status 1) after the receiver left, where it hung (the test's timeout)
    status = _tx(["--device", f"type=zmq,addr={addr}", "--seconds", "30", "--timeout", "1"])
    reader.join(10)
    assert len(frames) == 3
    assert status == 1
    assert "the receiver took no samples for 1.0 s" in capsys.readouterr().err


# --- 2. a restarted lockstep sender gets a fresh window --------------------------------------------------
@pytest.mark.timeout(60)
@pytest.mark.parametrize("receiver_binds", [False, True], ids=["sender-binds", "receiver-binds"])
def test_a_receiver_grants_a_fresh_window_to_each_sender_in_turn(free_port, receiver_binds):
    addr = f"tcp://127.0.0.1:{free_port}"
    rx = StreamReceiver(addr, EndpointOptions(bind=receiver_binds))
    got = []

    def consume():
        while True:
            frame = rx.recv_frame(4.0)
            if frame is None:
                return
            got.append(frame[1].shape[0])

    reader = threading.Thread(target=consume, daemon=True)
    reader.start()
    sent = []
    try:
        for _ in range(3):  # the first sender, then two restarts on the same address
            tx = StreamSender(addr, EndpointOptions(bind=not receiver_binds), rate_hz=2e6)
            try:
                sent.append(tx.send(np.ones(100_000, np.complex64), eob=True, timeout_s=5.0))
                assert tx.wait_acknowledged(5.0)
            finally:
                tx.close()
            time.sleep(0.2)
        reader.join(30)
    finally:
        rx.close()
    assert sent == [100_000] * 3
    assert sum(got) == 300_000


# --- 3. rx subtracts the gain the device set ----------------------------------------------------------------
@pytest.mark.timeout(60)
def test_rx_measures_with_the_gain_the_device_coerced(recording, capsys):
    powers = {}
    for gain in ("30", "30.4"):
        assert _rx(["--device", f"type=file,path={recording}", "--seconds", "0.3", "--json", "--gain-rx", gain]) == 0
        powers[gain] = [m["power_db"] for m in _json_lines(capsys.readouterr().out) if m["locked"]]
    assert powers["30"] and len(powers["30"]) == len(powers["30.4"])
    assert abs(powers["30"][-1] - EXPECTED_POWER_DB) < 0.5
    # 30.4 dB is set as 30 dB (1 dB steps): the same power, not 0.4 dB less
    assert np.allclose(powers["30.4"], powers["30"], atol=0.01)


# --- lower impact: the end of a recording ends rx at once ------------------------------------------------
@pytest.mark.timeout(20)
def test_rx_on_a_recording_stops_at_its_end_instead_of_waiting_for_the_timeout(recording, capsys):
    # waiting for the 60 s timeout would run past the test's timeout (20 s)
    status = _rx(["--device", f"type=file,path={recording}", "--seconds", "10", "--timeout", "60"])
    assert status == 0
    err = capsys.readouterr().err
    assert "the recording ended after 600000" in err


# --- 4. logs are written as measured and closed on SIGTERM; Ctrl-C gives one line, no traceback ---------
def _default_signals() -> None:
    """In the child, before exec: SIGINT as a terminal's foreground job has it. Run as a shell's
    background job, pytest and so every child inherit it ignored, and ``foxhunt rx`` rightly
    leaves an ignored signal ignored (it then played the whole recording and exited 0)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_rx(recording, *extra):
    proc = subprocess.Popen([*FOXHUNT, "rx", "--device", f"type=file,path={recording},clock=realtime",
                             "--seconds", "60", "--timeout", "30", "--json", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_signals)
    lines: list[str] = []

    def read():
        for line in proc.stdout:
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    return proc, lines, reader


def _end(proc, reader) -> str:
    """Wait for *proc* (its stdout is read by *reader*, not here) and return its stderr."""
    proc.wait(timeout=30)
    reader.join(10)
    return proc.stderr.read()


def _cleanup(proc) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    for pipe in (proc.stdout, proc.stderr):
        pipe.close()


def _wait_for(predicate, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.timeout(90)
def test_rx_logs_each_measurement_at_once_and_closes_them_on_sigterm(long_recording, tmp_path):
    logs = tmp_path / "logs"
    proc, lines, reader = _start_rx(long_recording, "--log", str(logs))
    try:
        assert _wait_for(lambda: len(lines) >= 5, 60), proc.stderr.read() if proc.poll() is not None else ""
        power = logs / "power_log.csv"
        # while running: what was printed is in the logs too (block buffering held it back)
        assert _wait_for(lambda: len(power.read_text().splitlines()) >= 1 + 5, 5)
        proc.send_signal(signal.SIGTERM)
        err = _end(proc, reader)
    finally:
        _cleanup(proc)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err
    assert "stopped by SIGTERM" in err
    measured = len(_json_lines("".join(lines)))
    for name in ("power_log.csv", "quality_log.csv"):
        assert len((logs / name).read_text().splitlines()) == 1 + measured


@pytest.mark.timeout(90)
def test_ctrl_c_on_rx_exits_130_with_one_summary_line(long_recording):
    proc, lines, reader = _start_rx(long_recording)
    try:
        assert _wait_for(lambda: len(lines) >= 2, 60)
        proc.send_signal(signal.SIGINT)
        err = _end(proc, reader)
    finally:
        _cleanup(proc)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert [line for line in err.splitlines() if line.strip()][-1].startswith("foxhunt rx: stopped by SIGINT; ")


# --- 5. --log and --pub errors are reported, exit 2 -------------------------------------------------------
@pytest.mark.timeout(30)
def test_rx_log_at_an_existing_file_is_an_error(free_port, tmp_path, capsys):
    existing = tmp_path / "afile"
    existing.write_text("")
    argv = ["--device", f"type=zmq,addr=tcp://127.0.0.1:{free_port}", "--seconds", "0.1", "--timeout", "0.5"]
    assert _rx([*argv, "--log", str(existing)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("foxhunt rx: error: --log ") and "afile" in err


@pytest.mark.timeout(30)
@pytest.mark.parametrize("pub", ["in-use", "tcp://127.0.0.1:notaport"])
def test_rx_pub_that_cannot_bind_is_an_error(free_port, pub, capsys):
    import zmq

    holder = zmq.Context.instance().socket(zmq.PUB)
    holder.linger = 0
    try:
        if pub == "in-use":
            port = holder.bind_to_random_port("tcp://127.0.0.1")
            pub = f"tcp://127.0.0.1:{port}"
        argv = ["--device", f"type=zmq,addr=tcp://127.0.0.1:{free_port}", "--seconds", "0.1", "--timeout", "0.5"]
        assert _rx([*argv, "--pub", pub]) == 2
    finally:
        holder.close(0)
    assert capsys.readouterr().err.startswith(f"foxhunt rx: error: --pub {pub}: cannot bind")


@pytest.mark.timeout(30)
def test_rx_pub_on_ipc_removes_its_socket_file(recording, tmp_path):
    path = tmp_path / "pub.sock"
    assert _rx(["--device", f"type=file,path={recording}", "--seconds", "0.1", "--pub", f"ipc://{path}"]) == 0
    assert not os.path.lexists(path)


# --- 6. rx checks --seconds and --timeout as tx does ------------------------------------------------------
@pytest.mark.timeout(30)
@pytest.mark.parametrize("option,value", [("--seconds", "nan"), ("--seconds", "inf"), ("--seconds", "-1"),
                                          ("--timeout", "nan"), ("--timeout", "-1")])
def test_rx_refuses_a_bad_duration(free_port, option, value, capsys):
    argv = {"--seconds": "0.1", "--timeout": "0.5"}
    argv[option] = value
    status = _rx(["--device", f"type=zmq,addr=tcp://127.0.0.1:{free_port}",
                  *(item for pair in argv.items() for item in pair)])
    assert status == 2
    assert capsys.readouterr().err.startswith(f"foxhunt rx: error: {option}=")


@pytest.mark.timeout(30)
def test_tx_refuses_a_bad_timeout(free_port, capsys):
    assert _tx(["--device", f"type=zmq,addr=tcp://127.0.0.1:{free_port}", "--seconds", "0.1", "--timeout", "nan"]) == 2
    assert capsys.readouterr().err.startswith("foxhunt tx: error: --timeout=")


# --- 7. a non-finite gain, rate or frequency is a ConfigError -------------------------------------------
def test_a_non_finite_gain_is_a_config_error():
    with pytest.raises(ConfigError):
        MetaRange(0.0, 76.0, 1.0).clip(float("nan"), clip_step=True)
    device = vusrp.open("type=zmq")
    for setter in (device.set_rx_gain, device.set_tx_gain, device.set_rx_rate, device.set_tx_rate):
        for value in (float("nan"), float("inf")):
            with pytest.raises(ConfigError):
                setter(value)
    assert MetaRange(0.0, 76.0, 1.0).clip(30.4, clip_step=True) == 30.0  # finite gains are coerced as before


@pytest.mark.timeout(30)
def test_tx_gain_nan_is_an_argument_error(free_port, capsys):
    assert _tx(["--device", f"type=zmq,addr=tcp://127.0.0.1:{free_port}", "--seconds", "0.01", "--timeout", "0.5",
                "--gain", "nan"]) == 2
    assert capsys.readouterr().err.startswith("foxhunt tx: error: set_tx_gain: gain nan")


# --- 8. bad device args found when the stream opens exit 2; runtime failures 1 ---------------------------
# (the zmq ones get their own free port: nothing binds a default address here)
_BAD_DEVICES = ["type=file", "type=gr,pattern=bogus,ADDR", "bind=maybe,ADDR", "curve=EMPTY,ADDR", "spp=0,ADDR",
                "window=0,ADDR", "addr=tcp://127.0.0.1:notaport", "hwm=-1,ADDR"]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("command", ["tx", "rx"])
@pytest.mark.parametrize("device", _BAD_DEVICES)
def test_bad_device_args_found_when_the_stream_opens_exit_2(command, device, free_port, tmp_path, capsys):
    device = device.replace("ADDR", f"addr=tcp://127.0.0.1:{free_port}").replace("EMPTY", str(tmp_path))
    main = _tx if command == "tx" else _rx
    assert main(["--device", device, "--seconds", "0.05", "--timeout", "0.5"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"foxhunt {command}: error: ") and "Traceback" not in err


@pytest.mark.timeout(30)
def test_argument_errors_exit_2_and_runtime_failures_1(free_port, capsys):
    addr = f"tcp://127.0.0.1:{free_port}"
    # a receiver that never comes: a failure of the run
    assert _tx(["--device", f"type=zmq,addr={addr}", "--seconds", "0.05", "--timeout", "0.5"]) == 1
    assert "the receiver took no samples" in capsys.readouterr().err
    assert _tx(["--device", f"type=zmq,addr=tcp://*:{free_port}", "--seconds", "0.05", "--timeout", "0.5"]) == 2
    assert "every interface" in capsys.readouterr().err
    for main in (_tx, _rx):
        assert main(["--device", f"type=zmq,addr={addr}", "--seconds", "0.05", "--timeout", "0.5",
                     "--center-freq", "nan"]) == 2
        assert "target_freq" in capsys.readouterr().err


# --- 9. CURVE keys: private, never replaced by accident ---------------------------------------------------
def test_secret_keys_are_private_and_never_silently_replaced(tmp_path):
    old_umask = os.umask(0o022)
    try:
        keys = create_keys(tmp_path / "keys")
    finally:
        os.umask(old_umask)
    assert stat.S_IMODE(keys.stat().st_mode) == 0o700
    for name in ("server.key_secret", "client.key_secret"):
        assert stat.S_IMODE((keys / name).stat().st_mode) == 0o600
    secret = (keys / "server.key_secret").read_bytes()
    with pytest.raises(ConfigError, match="--force"):
        create_keys(keys)
    assert (keys / "server.key_secret").read_bytes() == secret
    create_keys(keys, force=True)
    assert (keys / "server.key_secret").read_bytes() != secret
    assert sorted(p.name for p in keys.iterdir()) == ["authorized", "client.key", "client.key_secret",
                                                      "server.key", "server.key_secret"]


def test_vusrp_keys_refuses_existing_keys_and_files(tmp_path, capsys):
    assert vusrp_main(["keys", str(tmp_path / "k")]) == 0
    assert vusrp_main(["keys", str(tmp_path / "k")]) == 2
    assert "already holds CURVE keys" in capsys.readouterr().err
    assert vusrp_main(["keys", "--force", str(tmp_path / "k")]) == 0
    (tmp_path / "afile").write_text("")
    assert vusrp_main(["keys", str(tmp_path / "afile")]) == 2
    assert "is an existing file" in capsys.readouterr().err


# --- 10. python -m vusrp bench checks its arguments -------------------------------------------------------
@pytest.mark.timeout(30)
@pytest.mark.parametrize("argv", [["--transports", "foo"], ["--sizes", "abc"], ["--sizes", "0"],
                                  ["--sizes", "-1024"], ["--rounds", "0"], ["--samples", "0"]])
def test_vusrp_bench_refuses_bad_arguments(argv, capsys):
    assert vusrp_main(["bench", "--transports", "inproc", "--sizes", "1024", "--samples", "4096", *argv]) == 2
    assert capsys.readouterr().err.startswith("python -m vusrp bench: error: --")


# --- 11. python -m vusrp record: nothing recorded is a failure; a bad --samples an argument error -------
@pytest.mark.timeout(30)
def test_vusrp_record_of_nothing_fails(free_port, tmp_path, capsys):
    argv = ["record", "--device", f"type=zmq,addr=tcp://127.0.0.1:{free_port}", "--out", str(tmp_path / "cap"),
            "--timeout", "0.3"]
    assert vusrp_main([*argv, "--samples", "1000"]) == 1
    assert "recorded nothing" in capsys.readouterr().err
    assert vusrp_main([*argv, "--samples", "-1"]) == 2
    assert "--samples=-1" in capsys.readouterr().err


# --- lower impact: device args ----------------------------------------------------------------------------
def test_device_args_read_leading_zeros_and_refuse_keys_equal_after_stripping():
    assert parse_args("spp=010").int("spp", 0) == 10
    assert parse_args("spp=0x10").int("spp", 0) == 16
    with pytest.raises(ConfigError, match="given twice"):
        parse_args({"rate": "1e6", " rate": "2e6"})


@pytest.mark.parametrize("command, device_flags", [("tx", ("--device", "--gain", "--timeout")),
                                                   ("rx", ("--device", "--pub", "--log"))])
def test_plain_help_shows_the_device_mode_too(command, device_flags, capsys):
    """``foxhunt tx --help`` showed only the file options; the device ones needed ``--device X --help``."""
    from search import radio_cli

    main = radio_cli.tx_main if command == "tx" else radio_cli.rx_main
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "--seconds" in out and "With --device ARGS" in out
    for flag in device_flags:
        assert flag in out
