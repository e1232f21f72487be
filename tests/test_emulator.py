"""The channel emulator process: real sockets, real processes, known attenuation, mixing, poses."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import zmq

from channel import Pose, load_profile
from channel.emulator import (
    Emulator,
    EmulatorConfig,
    RxSpec,
    TxSpec,
    parse_endpoint_spec,
)
from channel.emulator import main as emulator_main
from channel.emulator_poses import MAX_POSE_BYTES, parse_pose_message, pose_message
from channel.errors import ConfigError, InputError
from channel.propagation import free_space_gain_db
from tests.test_system_helpers import wait_for
from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender

pytestmark = pytest.mark.timeout(120)

ATTENUATION_DB = 20.0
REF_POWER_DB = 37.786  # the default waveform at gain_rx_db=30 (docs/architecture.md), both modes


def _port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _attenuator(tmp_path: Path, db: float = ATTENUATION_DB) -> Path:
    path = tmp_path / "att.toml"
    path.write_text(f'[profile]\nname = "att"\n[link]\nfree_space = false\niq_scale_db = {-db}\n')
    return path


def _run_emulator(config: EmulatorConfig) -> tuple[Emulator, threading.Thread]:
    emu = Emulator(config)
    thread = threading.Thread(target=emu.run, daemon=True)
    thread.start()
    return emu, thread


def _stop(emu: Emulator, thread: threading.Thread) -> None:
    emu.stopping = True
    thread.join(10)
    emu.close()


def _collect(rx: StreamReceiver, total: int, timeout_s: float = 20.0) -> tuple[np.ndarray, list]:
    out, headers, got = [], [], 0
    while got < total:
        frame = rx.recv_frame(timeout_s)
        assert frame is not None, f"timed out after {got} of {total} samples"
        header, samples = frame
        out.append(np.array(samples))
        headers.append(header)
        got += samples.shape[0]
    return np.concatenate(out), headers


def _send_all(sender: StreamSender, x: np.ndarray) -> None:
    sender.send(x, sob=True, eob=True, timeout_s=20.0)


# ---- parsing and refusal -----------------------------------------------------------------------
def test_endpoint_specs_parse_and_refuse_bad_values():
    tx = parse_endpoint_spec("name=r1,addr=tcp://127.0.0.1:5000,east=10,north=-3,up=1.5", "tx")
    assert tx == TxSpec("r1", "tcp://127.0.0.1:5000", Pose(0.0, 10.0, -3.0, 1.5))
    rx = parse_endpoint_spec("name=u1,addr=ipc:///tmp/x,vehicle=uav1,up=40", "rx")
    assert rx.vehicle == "uav1" and rx.pose.up_m == 40.0
    with pytest.raises(ConfigError, match="unknown keys"):
        parse_endpoint_spec("name=r1,addr=tcp://127.0.0.1:5000,gain=3", "tx")
    with pytest.raises(ConfigError, match="addr="):
        parse_endpoint_spec("name=r1", "tx")
    with pytest.raises(ConfigError, match="east"):
        parse_endpoint_spec("name=r1,addr=tcp://127.0.0.1:1,east=nan", "tx")


@pytest.mark.parametrize("extra, message", [
    (["--rate=-2e6"], "--rate"),
    (["--block", "0"], "--block"),
    (["--clock", "fast"], None),
    (["--rx-timeout", "0"], "--rx-timeout"),
    (["--profile", "no-such-profile"], "unknown channel profile"),
])
def test_out_of_range_parameters_are_refused_before_anything_starts(capsys, extra, message):
    argv = ["--tx", "name=r,addr=tcp://127.0.0.1:1", "--rx", "name=u,addr=tcp://127.0.0.1:2", *extra]
    if message is None:
        with pytest.raises(SystemExit) as exc:
            emulator_main(argv)
        assert exc.value.code == 2
        return
    assert emulator_main(argv) == 2
    assert message in capsys.readouterr().err


def test_wildcard_bind_is_refused_by_default(capsys):
    argv = ["--tx", "name=r,addr=tcp://127.0.0.1:1", "--rx", f"name=u,addr=tcp://0.0.0.0:{_port()}"]
    assert emulator_main(argv) == 2
    assert "every interface" in capsys.readouterr().err


# ---- pose messages ------------------------------------------------------------------------------
def test_pose_messages_round_trip_and_bad_ones_name_the_field():
    pose = Pose(1.5, 10.0, -20.0, 40.0, 1.0, -2.0, 90.0, 5.0, 0.0, 0.5)
    vehicle, got, final, seq = parse_pose_message(pose_message("uav1", pose, final=True, seq=3))
    assert (vehicle, got, final, seq) == ("uav1", pose, True, 3)
    bad = {
        b"[1, 2]": "JSON object",
        b'{"vehicle": "u", "t_s": 0, "east_m": 0, "north_m": 0}': "'up_m' is missing",
        b'{"vehicle": "u", "t_s": 0, "east_m": 0, "north_m": 0, "up_m": 1e300}': "'up_m'",
        b'{"vehicle": "u", "t_s": -1, "east_m": 0, "north_m": 0, "up_m": 0}': "'t_s'",
        b'{"vehicle": "u", "t_s": 0, "east_m": 0, "north_m": 0, "up_m": 0, "pickle": 1}': "unknown keys",
        b'{"vehicle": "u", "t_s": 0, "east_m": "x", "north_m": 0, "up_m": 0}': "'east_m'",
        b"\xff\xfe": "not JSON",
        b" " * (MAX_POSE_BYTES + 1): "exceeds",
    }
    bad[b'{"vehicle": "u", "t_s": 0, "east_m": 0, "north_m": 0, "up_m": 0, "seq": -1}'] = "'seq'"
    for raw, message in bad.items():
        with pytest.raises(InputError, match=message):
            parse_pose_message(raw)


def test_numbered_poses_in_any_order_cover_only_up_to_the_first_hole():
    from channel.emulator_poses import PoseTrackBuffer

    track = PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 0.0))
    poses = [Pose(0.1 * k, 10.0 * k, 0.0, 40.0) for k in range(5)]
    assert track.add(poses[2], 2) and track.horizon_s == -math.inf  # 0 and 1 missing
    assert track.add(poses[0], 0) and track.horizon_s == 0.0
    assert not track.add(poses[0], 0)  # a re-sent pose is ignored
    assert track.add(poses[1], 1) and track.horizon_s == pytest.approx(0.2)
    assert track.at(0.15).east_m == pytest.approx(15.0)
    assert track.add(poses[4], 4, final=True) and not track.final
    assert track.add(poses[3], 3) and track.final and track.horizon_s == math.inf


# ---- in-process emulator on real sockets -----------------------------------------------------
def _two_by_two(tmp_path, clock="lockstep", seed=5, profile=None, poses_addr=""):
    txs = [TxSpec(f"r{i}", f"tcp://127.0.0.1:{_port()}", Pose(0.0, 100.0 * i, 50.0, 1.5)) for i in range(2)]
    rxs = [RxSpec(f"u{j}", f"tcp://127.0.0.1:{_port()}", Pose(0.0, 30.0, 30.0 * j, 40.0), vehicle=f"uav{j}")
           for j in range(2)]
    prof = profile or load_profile("twin2023")
    return EmulatorConfig(profile=prof, txs=txs, rxs=rxs, clock=clock, seed=seed, block=8192,
                          poses_addr=poses_addr, stats_path=tmp_path / "stats.json")


def _through(config: EmulatorConfig, xs: list[np.ndarray]) -> list[np.ndarray]:
    senders = [StreamSender(t.addr, EndpointOptions(bind=True), rate_hz=config.rate_hz, spp=8192, stream_id=i)
               for i, t in enumerate(config.txs)]
    try:
        emu, thread = _run_emulator(config)
        receivers = [StreamReceiver(r.addr, EndpointOptions(bind=False)) for r in config.rxs]
        try:
            for r in receivers:
                r.start()
            feeders = [threading.Thread(target=_send_all, args=(s, x)) for s, x in zip(senders, xs)]
            for f in feeders:
                f.start()
            outs = [_collect(r, xs[0].size)[0] for r in receivers]
            for f in feeders:
                f.join(10)
            thread.join(10)
            assert emu.finished
            return outs
        finally:
            for r in receivers:
                r.close(0)
            _stop(emu, thread)
    finally:
        for s in senders:
            s.close(0)


def test_each_receiver_gets_the_sum_of_its_links(tmp_path, rng):
    config = _two_by_two(tmp_path)
    n = 40000
    xs = [(rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64) * 0.1 for _ in range(2)]
    outs = _through(config, xs)
    # the same realisations applied directly, block by block (the emulator's block size)
    from channel.link import Link

    prof = config.profile
    quiet = prof.replace(noise={"enabled": False})
    rngs = np.random.default_rng(config.seed).spawn(4)
    for j, out in enumerate(outs):
        links = [Link(prof if i == 0 else quiet, config.txs[i].pose, rngs[j * 2 + i]) for i in range(2)]
        expected = []
        for start in range(0, n, config.block):
            stop = min(start + config.block, n)
            p0 = config.rxs[j].pose.__class__(**{**config.rxs[j].pose.__dict__, "t_s": start / config.rate_hz})
            p1 = config.rxs[j].pose.__class__(**{**config.rxs[j].pose.__dict__, "t_s": stop / config.rate_hz})
            y = links[0].apply_iq(xs[0][start:stop], p0, p1) + links[1].apply_iq(xs[1][start:stop], p0, p1)
            expected.append(y)
        np.testing.assert_array_equal(out, np.concatenate(expected))
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["finished"] and all(r["dropped_samples"] == 0 for r in stats["rx"].values())
    assert all(t["samples"] == n and t["lost_samples"] == 0 for t in stats["tx"].values())


def test_lockstep_is_deterministic_for_a_seed(tmp_path, rng):
    n = 30000
    xs = [(rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64) * 0.1 for _ in range(2)]
    a = _through(_two_by_two(tmp_path, seed=9), xs)
    b = _through(_two_by_two(tmp_path, seed=9), xs)
    c = _through(_two_by_two(tmp_path, seed=10), xs)
    for x, y in zip(a, b):
        assert x.tobytes() == y.tobytes()
    assert a[0].tobytes() != c[0].tobytes()


def test_poses_over_zeromq_set_the_free_space_loss(tmp_path):
    """A UAV moved by pose messages: the output power follows Friis at each pose (0.01 dB)."""
    poses_addr = f"tcp://127.0.0.1:{_port()}"
    tx = TxSpec("r0", f"tcp://127.0.0.1:{_port()}", Pose(0.0, 0.0, 0.0, 0.0))
    rx = RxSpec("u0", f"tcp://127.0.0.1:{_port()}", Pose(0.0, 0.0, 0.0, 0.0), vehicle="uav1")
    config = EmulatorConfig(profile=load_profile("free"), txs=[tx], rxs=[rx], block=10000, poses_addr=poses_addr)
    n = 60000
    x = np.ones(n, np.complex64)
    ctx = zmq.Context()
    push = ctx.socket(zmq.PUSH)
    push.linger = 0
    sender = StreamSender(tx.addr, EndpointOptions(bind=True), rate_hz=config.rate_hz, spp=10000)
    emu, thread = _run_emulator(config)
    receiver = StreamReceiver(rx.addr, EndpointOptions(bind=False))
    try:
        push.connect(poses_addr)
        feeder = threading.Thread(target=_send_all, args=(sender, x))
        feeder.start()
        # stay at 100 m until t = 0.01 s, then jump to 400 m (held to the end: final)
        push.send(b"not json")  # counted, skipped
        push.send(pose_message("uav1", Pose(0.0, 100.0, 0.0, 0.0)))
        push.send(pose_message("uav1", Pose(0.01, 100.0, 0.0, 0.0)))
        push.send(pose_message("uav1", Pose(0.0100001, 400.0, 0.0, 0.0), final=True))
        y, _ = _collect(receiver, n)
        feeder.join(10)
        thread.join(10)
        power = 20 * np.log10(np.abs(y))
        near, far = float(free_space_gain_db(np.array([100.0]), 3.4e9)[0]), \
            float(free_space_gain_db(np.array([400.0]), 3.4e9)[0])
        # poses are evaluated at block ends (every 10000 samples here) and interpolated within
        assert np.allclose(power[:20000], near, atol=0.01)
        assert np.allclose(power[30000:], far, atol=0.01)
        assert emu.poses.stats.bad == 1 and emu.poses.stats.received == 3
    finally:
        receiver.close(0)
        _stop(emu, thread)
        sender.close(0)
        push.close()
        ctx.term()


# ---- the real processes: foxhunt tx -> emulator -> foxhunt rx ------------------------------------
def _listening(addr: str, proc: subprocess.Popen) -> bool:
    """Whether something accepts TCP connections at *addr* (``tcp://host:port``)."""
    assert proc.poll() is None, f"the emulator exited with status {proc.returncode} before it listened"
    host, port = addr.removeprefix("tcp://").rsplit(":", 1)
    try:
        socket.create_connection((host, int(port)), timeout=1.0).close()
        return True
    except OSError:
        return False


def _connected(addr: str, proc: subprocess.Popen) -> bool:
    """Whether a TCP connection to *addr*'s port is established (Linux's /proc/net/tcp)."""
    assert proc.poll() is None, f"the receiver exited with status {proc.returncode} before it connected"
    port = int(addr.rsplit(":", 1)[1])
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        if int(local.split(":")[1], 16) == port and state == "01":  # 01: ESTABLISHED
            return True
    return False


def _proc(tmp_path: Path, name: str, args: list[str]) -> subprocess.Popen:
    with open(tmp_path / f"{name}.out", "w") as out, open(tmp_path / f"{name}.err", "w") as err:
        return subprocess.Popen([sys.executable, "-m", *args], stdout=out, stderr=err, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_processes_measure_the_known_attenuation(tmp_path, clock):
    tx_addr, rx_addr = f"tcp://127.0.0.1:{_port()}", f"tcp://127.0.0.1:{_port()}"
    seconds = "1.0"
    stats = tmp_path / "emu.json"
    # The emulator first, the receiver once it has bound the receivers' port: in realtime the
    # transmitter's second of samples goes by whether or not anyone listens, and an emulator
    # that started late under load had let all of it go (the receiver then saw nothing).
    procs = {"channel": _proc(tmp_path, "channel", [
        "channel", "serve", "--profile", str(_attenuator(tmp_path)), "--clock", clock,
        "--tx", f"name=rover1,addr={tx_addr}", "--rx", f"name=uav1,addr={rx_addr}", "--stats", str(stats)])}
    try:
        wait_for(lambda: _listening(rx_addr, procs["channel"]), 60.0, f"the emulator to listen at {rx_addr}")
        procs["rx"] = _proc(tmp_path, "rx", ["search", "rx", "--mode", "aerpaw", "--json", "--device",
                                             f"type=zmq,addr={rx_addr},clock={clock}", "--seconds", seconds,
                                             "--timeout", "20" if clock == "lockstep" else "3"])
        # and the transmitter once the receiver is connected: a receiver reports what was lost in
        # its own stream, so samples dropped before it joined would be in the emulator's count only
        wait_for(lambda: _connected(rx_addr, procs["rx"]), 60.0, f"the receiver to connect to {rx_addr}")
        procs["tx"] = _proc(tmp_path, "tx", ["search", "tx", "--device", f"type=zmq,addr={tx_addr},clock={clock}",
                                             "--seconds", seconds])
        for name in ("rx", "tx", "channel"):
            assert procs[name].wait(timeout=90) == 0, (tmp_path / f"{name}.err").read_text()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    out = (tmp_path / "rx.out").read_text()
    err = (tmp_path / "rx.err").read_text()
    records = [json.loads(line) for line in out.splitlines()]
    # realtime: whatever was sent before the emulator (or the receiver) joined is gone, as on air
    assert len(records) >= (25 if clock == "lockstep" else 5)
    locked = [r["power_db"] for r in records if r["locked"]]
    # the vusrp noise floor (-100 dBFS) is 60 dB below: the reading is the attenuation to 0.05 dB
    assert abs(float(np.median(locked)) - (REF_POWER_DB - ATTENUATION_DB)) < 0.05
    summary = json.loads(stats.read_text())
    dropped = summary["rx"]["uav1"]["dropped_samples"]
    # every sample the emulator dropped is reported by the receiver as an overflow, exactly
    assert f" {dropped} lost" in err.splitlines()[-1]
    if clock == "lockstep":
        assert dropped == 0 and summary["late_samples"] == 0
        assert "0 overflows, 0 lost" in err
