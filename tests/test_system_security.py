"""Security of the system: CURVE end to end through the emulator process, an unauthenticated
client rejected, loopback binds by default, bounded messages, no pickle on any wire."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zmq

from vusrp.endpoint import EndpointOptions, StreamReceiver
from vusrp.security import create_keys

pytestmark = pytest.mark.timeout(120)
REPO = Path(__file__).resolve().parent.parent


def _port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _proc(tmp_path: Path, name: str, args: list[str]) -> subprocess.Popen:
    with open(tmp_path / f"{name}.out", "w") as out, open(tmp_path / f"{name}.err", "w") as err:
        return subprocess.Popen([sys.executable, "-m", *args], stdout=out, stderr=err, stdin=subprocess.DEVNULL)


def test_curve_end_to_end_through_the_emulator_and_an_unauthenticated_client_is_rejected(tmp_path):
    keys = create_keys(tmp_path / "keys")
    # a second, unauthorised key pair (not in keys/authorized)
    import zmq.auth

    zmq.auth.create_certificates(keys, "intruder")
    tx_addr, rx_addr = f"tcp://127.0.0.1:{_port()}", f"tcp://127.0.0.1:{_port()}"
    stats = tmp_path / "emu.json"
    procs = {
        "tx": _proc(tmp_path, "tx", ["search", "tx", "--device", f"type=zmq,addr={tx_addr},curve={keys}",
                                     "--seconds", "0.5"]),
        "channel": _proc(tmp_path, "channel", [
            "channel", "serve", "--profile", str(REPO / "channel" / "profiles" / "free.toml"), "--curve", str(keys),
            "--tx", f"name=rover1,addr={tx_addr}", "--rx", f"name=uav1,addr={rx_addr},up=40", "--stats", str(stats)]),
    }
    plain = StreamReceiver(rx_addr, EndpointOptions(bind=False, linger_ms=0))
    ctx = zmq.Context()
    intruder = ctx.socket(zmq.DEALER)
    intruder.linger = 0
    public, secret = zmq.auth.load_certificate(keys / "intruder.key_secret")
    server_public, _ = zmq.auth.load_certificate(keys / "server.key")
    intruder.curve_publickey, intruder.curve_secretkey, intruder.curve_serverkey = public, secret, server_public
    intruder.connect(rx_addr)
    try:
        # neither the plain client nor the unauthorised key gets a single frame
        plain.start()
        intruder.send_multipart([b"\0" * 56])
        assert plain.recv_frame(2.0) is None
        assert intruder.poll(500) == 0
        # the authorised client gets the whole stream
        rx = _proc(tmp_path, "rx", ["search.nodes.rx_probe", f"type=zmq,addr={rx_addr},curve={keys}", "1000000",
                                    "--power"])
        assert rx.wait(60) == 0, (tmp_path / "rx.err").read_text()
        assert procs["tx"].wait(30) == 0, (tmp_path / "tx.err").read_text()
        assert procs["channel"].wait(30) == 0, (tmp_path / "channel.err").read_text()
    finally:
        plain.close(0)
        intruder.close()
        ctx.term()
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    got = json.loads((tmp_path / "rx.out").read_text())
    assert got["samples"] == 1_000_000 and got["lost_samples"] == 0
    # the sounder waveform's mean power (amplitude 0.6 RRC chips) less the free-space loss at 40 m
    from channel.propagation import free_space_gain_db
    from sounder import Transmitter

    ref = Transmitter().generate(1_000_000)
    expected = 10 * np.log10(np.mean(np.abs(ref) ** 2)) + float(free_space_gain_db(np.array([40.0]), 3.4e9)[0])
    assert abs(got["power_dbfs"] - expected) < 0.05
    summary = json.loads(stats.read_text())
    assert summary["rx"]["uav1"]["bad_frames"] == 0 and summary["rx"]["uav1"]["dropped_samples"] == 0


def test_oversized_pose_messages_never_reach_the_emulator(tmp_path):
    """libzmq drops a pose message above 4 KiB (ZMQ_MAXMSGSIZE); the emulator keeps working."""
    from channel import Pose, load_profile
    from channel.emulator import Emulator, EmulatorConfig, RxSpec, TxSpec
    from channel.emulator_poses import pose_message

    poses = f"tcp://127.0.0.1:{_port()}"
    emu = Emulator(EmulatorConfig(profile=load_profile("free"), txs=[TxSpec("r", f"tcp://127.0.0.1:{_port()}",
                                                                           Pose(0, 0, 0, 0))],
                                  rxs=[RxSpec("u", f"tcp://127.0.0.1:{_port()}", Pose(0, 0, 0, 40), "uav1")],
                                  poses_addr=poses))
    ctx = zmq.Context()
    push = ctx.socket(zmq.PUSH)
    push.linger = 0
    try:
        push.connect(poses)
        push.send(b"{" + b" " * 100_000 + b"}")
        import time

        time.sleep(0.3)
        emu.poses.drain()
        assert emu.poses.stats.received == 0 and emu.poses.stats.bad == 0  # never delivered
        push.close()
        push = ctx.socket(zmq.PUSH)  # libzmq dropped that peer: a new one is heard again
        push.linger = 0
        push.connect(poses)
        push.send(pose_message("uav1", Pose(0.0, 1.0, 2.0, 40.0)))
        deadline = time.monotonic() + 5
        while emu.poses.stats.received == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
            emu.poses.drain()
        assert emu.poses.stats.received == 1
    finally:
        push.close()
        ctx.term()
        emu.close()


def test_node_sockets_bind_loopback_only_by_default(tmp_path, capsys):
    from search.nodes.strategy import main as strategy_main

    assert strategy_main(["--pull", f"tcp://0.0.0.0:{_port()}", "--poses", f"tcp://127.0.0.1:{_port()}", "--uav", "u",
                          "--rover", "r", "--record", str(tmp_path / "r.jsonl")]) == 2
    assert "every interface" in capsys.readouterr().err
    assert not (tmp_path / "r.jsonl").exists()


def test_no_pickle_on_any_wire():
    """The system's sockets carry fixed binary headers, raw samples and JSON: never pickle."""
    files = [*REPO.glob("channel/emulator*.py"), *REPO.glob("search/nodes/*.py"), REPO / "search" / "supervisor.py",
             REPO / "search" / "run_cli.py", *REPO.glob("vusrp/*.py")]
    assert len(files) > 10
    pattern = re.compile(r"\bpickle\b|_pyobj\(|\bmarshal\b|\bshelve\b")
    offenders = [f.name for f in files if pattern.search(f.read_text())]
    assert offenders == []
