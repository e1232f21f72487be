"""``foxhunt tx``/``foxhunt rx`` on devices: two OS processes over ZeroMQ, and real GNU Radio peers."""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import numpy as np
import pytest

from tests.peers import need_gnuradio, run_gr

FOXHUNT = [sys.executable, "-m", "search"]
RATE = 2e6
# the sounder's power scale: the default waveform, unattenuated, at gain 30 dB reads 37.8 dB
EXPECTED_POWER_DB = 37.8
POWER_TOL_DB = 0.5


def _measurements(stdout: str) -> list[dict]:
    return [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]


def test_tx_and_rx_as_separate_processes_over_zmq(free_port, tmp_path):
    addr = f"tcp://127.0.0.1:{free_port}"
    tx = subprocess.Popen([*FOXHUNT, "tx", "--device", f"type=zmq,addr={addr}", "--seconds", "0.5", "--json"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        rx = subprocess.run([*FOXHUNT, "rx", "--device", f"type=zmq,addr={addr},noise_dbfs=-90", "--seconds", "0.5",
                             "--mode", "aerpaw", "--json", "--log", str(tmp_path / "logs")],
                            capture_output=True, text=True, timeout=60)
        tx_out, tx_err = tx.communicate(timeout=60)
    finally:
        if tx.poll() is None:
            tx.kill()
            tx.wait()
    assert tx.returncode == 0, tx_err
    assert json.loads(tx_out)["samples"] == int(0.5 * RATE)
    assert rx.returncode == 0, rx.stderr
    ms = _measurements(rx.stdout)
    assert len(ms) == int(0.5 * RATE) // 65520
    locked = [m for m in ms if m["locked"]]
    assert len(locked) >= len(ms) - 1
    assert all(abs(m["power_db"] - EXPECTED_POWER_DB) < POWER_TOL_DB for m in locked)
    power_log = (tmp_path / "logs" / "power_log.csv").read_text().splitlines()
    assert power_log[0].startswith("timestamp_unix_s,t_s,period,power_db")
    assert len(power_log) == len(ms) + 1


def test_rx_publishes_measurements_on_pub(free_port, tmp_path):
    import socket

    import zmq

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        pub_port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{free_port}"
    ctx = zmq.Context.instance()
    sub = ctx.socket(zmq.SUB)
    sub.linger = 0
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.rcvtimeo = 30000
    sub.connect(f"tcp://127.0.0.1:{pub_port}")
    rx = subprocess.Popen([*FOXHUNT, "rx", "--device", f"type=zmq,addr={addr}", "--seconds", "1.0", "--mode", "aerpaw",
                           "--pub", f"tcp://127.0.0.1:{pub_port}"], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    try:
        tx = subprocess.run([*FOXHUNT, "tx", "--device", f"type=zmq,addr={addr}", "--seconds", "1.0"],
                            capture_output=True, text=True, timeout=60)
        assert tx.returncode == 0, tx.stderr
        message = json.loads(sub.recv_string())
        assert {"period", "power_db", "quality_db", "locked"} <= set(message)
        rx.communicate(timeout=60)
    finally:
        sub.close()
        if rx.poll() is None:
            rx.kill()
            rx.wait()
    assert rx.returncode == 0


@pytest.mark.gnuradio
def test_rx_measures_a_gnuradio_push_sink(free_port, tmp_path):
    need_gnuradio()
    wave = tmp_path / "wave.cf32"
    seconds = 0.5
    made = subprocess.run([*FOXHUNT, "tx", "--seconds", str(seconds), "--out", str(wave)], capture_output=True,
                          text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    addr = f"tcp://127.0.0.1:{free_port}"
    script = f"""
        import time
        from gnuradio import gr, blocks, zeromq
        tb = gr.top_block()
        src = blocks.file_source(gr.sizeof_gr_complex, {str(wave)!r}, False)
        sink = zeromq.push_sink(gr.sizeof_gr_complex, 1, {addr!r}, 100, False, -1)
        tb.connect(src, sink)
        tb.run()
        time.sleep(3.0)  # let the last messages leave before the socket closes
    """
    errors: list[BaseException] = []

    def gr_side() -> None:
        try:
            run_gr(script, timeout=90)
        except BaseException as exc:  # surfaced in the main thread
            errors.append(exc)

    thread = threading.Thread(target=gr_side)
    thread.start()
    rx = subprocess.run([*FOXHUNT, "rx", "--device", f"type=gr,addr={addr},pattern=pull", "--seconds", str(seconds),
                         "--mode", "aerpaw", "--json", "--timeout", "20"], capture_output=True, text=True, timeout=90)
    thread.join(120)
    assert not errors, errors
    assert rx.returncode == 0, rx.stderr
    ms = _measurements(rx.stdout)
    assert len(ms) == int(seconds * RATE) // 65520
    locked = [m for m in ms if m["locked"]]
    assert len(locked) >= len(ms) - 1
    assert all(abs(m["power_db"] - EXPECTED_POWER_DB) < POWER_TOL_DB for m in locked)


@pytest.mark.gnuradio
def test_tx_feeds_a_gnuradio_pull_source_exactly(free_port, tmp_path):
    need_gnuradio()
    seconds = 0.25
    total = int(seconds * RATE)
    reference = tmp_path / "ref.cf32"
    made = subprocess.run([*FOXHUNT, "tx", "--seconds", str(seconds), "--out", str(reference)], capture_output=True,
                          text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    received = tmp_path / "gr.cf32"
    addr = f"tcp://127.0.0.1:{free_port}"
    script = f"""
        import time
        from gnuradio import gr, blocks, zeromq
        tb = gr.top_block()
        src = zeromq.pull_source(gr.sizeof_gr_complex, 1, {addr!r}, 100, False, -1)
        head = blocks.head(gr.sizeof_gr_complex, {total})
        sink = blocks.file_sink(gr.sizeof_gr_complex, {str(received)!r}, False)
        sink.set_unbuffered(True)
        tb.connect(src, head, sink)
        tb.start()
        # a done head does not stop a pull_source flowgraph in 3.10: wait for the items, then stop
        deadline = time.monotonic() + 60
        while head.nitems_written(0) < {total} and time.monotonic() < deadline:
            time.sleep(0.05)
        tb.stop()
        tb.wait()
    """
    errors: list[BaseException] = []

    def gr_side() -> None:
        try:
            run_gr(script, timeout=90)
        except BaseException as exc:
            errors.append(exc)

    thread = threading.Thread(target=gr_side)
    thread.start()
    tx = subprocess.run([*FOXHUNT, "tx", "--device", f"type=gr,addr={addr},pattern=push,bind=1", "--seconds",
                         str(seconds), "--json"], capture_output=True, text=True, timeout=90)
    thread.join(120)
    assert not errors, errors
    assert tx.returncode == 0, tx.stderr
    got = np.fromfile(received, dtype=np.complex64)
    want = np.fromfile(reference, dtype=np.complex64)
    assert want.size == total
    np.testing.assert_array_equal(got, want)


def test_rx_from_a_sigmf_recording_stops_quietly_when_its_reader_goes(tmp_path):
    recording = tmp_path / "wave.sigmf-meta"
    made = subprocess.run([*FOXHUNT, "tx", "--seconds", "0.5", "--out", str(recording)], capture_output=True,
                          text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    rx = subprocess.Popen([*FOXHUNT, "rx", "--device", f"type=file,path={recording},noise_dbfs=off", "--seconds",
                           "0.5", "--mode", "aerpaw", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True)
    try:
        first = json.loads(rx.stdout.readline())  # like `| head -1`: read one line, then go away
        rx.stdout.close()
        err = rx.stderr.read()
        assert rx.wait(60) == 0, err
    finally:
        if rx.poll() is None:
            rx.kill()
            rx.wait()
        rx.stderr.close()
    assert first["period"] == 0
    assert "Traceback" not in err and "BrokenPipe" not in err
