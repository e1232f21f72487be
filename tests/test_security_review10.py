"""Review 10 (security and robustness): bracketed and zoned wildcard binds, CURVE set-up that
fails after its authenticator started, key file modes, malformed messages into the strategy and
vehicle nodes and the process chain, leftover ipc socket files, per-part message limits and the
alignment of received samples.

Loopback only (tcp on 127.0.0.1 at ports picked free, ipc in private temporary folders,
inproc); every test that could hang on the code before the fix runs its risky part in a child
process with a timeout, or has a pytest timeout.
"""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender
from vusrp.errors import SecurityError
from vusrp.security import CurveKeys, check_bind_address, create_keys
from vusrp.wire import HEADER_SIZE, Flag, Format, FrameHeader, decode_parts, encode_frame

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(REPO), "MPLBACKEND": "Agg"}


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _child(code: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    """Run *code* in a fresh interpreter of this checkout (a hang ends as TimeoutExpired, a failure)."""
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=REPO, env=ENV, capture_output=True,
                          text=True, timeout=timeout_s)


def _configure(keys: CurveKeys, server: bool) -> None:
    """configure_server / configure_client on a socket of a context of its own, all closed after."""
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    auth = None
    try:
        if server:
            auth = keys.configure_server(sock)
        else:
            keys.configure_client(sock)
    finally:
        sock.close(0)
        if auth is not None:
            auth.stop()
        ctx.term()


# ---- 1. wildcards in brackets and with a zone ------------------------------------------------


@pytest.mark.parametrize("host", ["[*]", "*%1", "*%lo", "[*%1]", "[*%lo]", "[0.0.0.0%lo]"])
def test_bracketed_or_zoned_wildcards_are_refused(host):
    # libzmq drops the brackets and the %zone before it compares the host with '*': all bind 0.0.0.0
    with pytest.raises(SecurityError, match="allow_wildcard"):
        check_bind_address(f"tcp://{host}:5999")
    check_bind_address(f"tcp://{host}:5999", allow_wildcard=True)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("host", ["[*]", "*%lo"])
def test_an_endpoint_refuses_to_bind_every_interface_through_a_bracketed_or_zoned_wildcard(host):
    with pytest.raises(SecurityError):
        sender = StreamSender(f"tcp://{host}:{_port()}", EndpointOptions(bind=True, linger_ms=0))
        sender.close(0)  # (only reached where the bind went through)


def test_loopback_hosts_in_brackets_or_with_a_zone_still_pass():
    check_bind_address("tcp://[::1]:5999")
    check_bind_address("tcp://127.0.0.1:5999")


# ---- 2. a CURVE server whose keys fail to load: SecurityError, no hang -----------------------


def _keys_without_server_secret(root: Path) -> Path:
    keys = create_keys(root / "keys")
    (keys / "server.key_secret").unlink()
    return keys


_OPEN_CASES = {
    "sender": "StreamSender(addr, EndpointOptions(bind=True, curve=keys, linger_ms=0))",
    "receiver": "StreamReceiver(addr, EndpointOptions(bind=True, curve=keys))",
    "poses": "PoseInput(addr, 'pull', {}, curve=keys)",
}


def _open_in_child(keys: Path, case: str) -> subprocess.CompletedProcess:
    return _child(f"""
        import sys
        from channel.emulator_poses import PoseInput
        from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender
        from vusrp.security import CurveKeys
        keys = CurveKeys({str(keys)!r})
        addr = "tcp://127.0.0.1:{_port()}"
        try:
            {_OPEN_CASES[case]}
        except BaseException as exc:
            print("RAISED", type(exc).__name__, exc)
        else:
            print("OPENED")
        """, timeout_s=45)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("case", sorted(_OPEN_CASES))
def test_a_missing_server_secret_key_raises_and_does_not_hang(tmp_path, case):
    keys = _keys_without_server_secret(tmp_path)
    done = _open_in_child(keys, case)  # before the fix: the started authenticator made ctx.term() hang
    assert done.returncode == 0, done.stderr
    assert "RAISED SecurityError" in done.stdout and "server.key_secret is missing" in done.stdout, done.stdout


@pytest.mark.timeout(120)
@pytest.mark.parametrize("content, why", [
    ("# no keys at all\n", "cannot be read as a CURVE key"),
    ('metadata\ncurve\n    public-key = "short"\n    secret-key = "short"\n', "not a 40-character"),
])
def test_a_corrupt_server_secret_key_raises_security_error_naming_the_file(tmp_path, content, why):
    keys = create_keys(tmp_path / "keys")
    secret = keys / "server.key_secret"
    secret.write_text(content)
    os.chmod(secret, 0o600)
    done = _open_in_child(keys, "sender")
    assert done.returncode == 0, done.stderr
    assert "RAISED SecurityError" in done.stdout, done.stdout
    assert str(secret) in done.stdout and why in done.stdout, done.stdout


@pytest.mark.timeout(120)
def test_the_authenticator_is_stopped_when_configuring_fails_after_it_started(tmp_path):
    keys = create_keys(tmp_path / "keys")
    done = _child(f"""
        import threading, zmq
        from zmq.auth.thread import ThreadAuthenticator
        from vusrp.security import CurveKeys

        def boom(self, *args, **kwargs):
            raise RuntimeError("configure_curve failed")

        ThreadAuthenticator.configure_curve = boom
        ctx = zmq.Context()
        sock = ctx.socket(zmq.DEALER)
        try:
            CurveKeys({str(keys)!r}).configure_server(sock)
        except RuntimeError:
            pass
        sock.close(0)
        ctx.term()  # hangs while an authenticator still holds its sockets
        print("TERMINATED", [t.name for t in threading.enumerate() if t is not threading.main_thread()])
        """, timeout_s=45)
    assert done.returncode == 0, done.stderr
    assert "TERMINATED []" in done.stdout, done.stdout


# ---- 9. key file modes ----------------------------------------------------------------------


def test_create_keys_writes_modes_that_curve_keys_accepts(tmp_path):
    keys = create_keys(tmp_path / "keys")
    for name in ("server.key_secret", "client.key_secret"):
        assert stat.S_IMODE((keys / name).stat().st_mode) == 0o600
    for folder in (keys, keys / "authorized"):
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    _configure(CurveKeys(keys), server=True)
    _configure(CurveKeys(keys), server=False)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name, mode, server", [
    ("server.key_secret", 0o644, True),
    ("server.key_secret", 0o640, True),
    ("server.key_secret", 0o666, True),
    ("client.key_secret", 0o644, False),
    ("client.key_secret", 0o604, False),
])
def test_a_secret_key_readable_by_group_or_others_is_refused(tmp_path, name, mode, server):
    keys = create_keys(tmp_path / "keys")
    os.chmod(keys / name, mode)
    with pytest.raises(SecurityError) as info:
        _configure(CurveKeys(keys), server=server)
    assert str(keys / name) in str(info.value) and f"{mode:04o}" in str(info.value)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("target, mode", [("authorized", 0o777), ("authorized", 0o770), ("authorized", 0o702),
                                          ("authorized/client.key", 0o666), ("authorized/client.key", 0o664)])
def test_an_authorized_folder_or_key_writable_by_group_or_others_is_refused(tmp_path, target, mode):
    keys = create_keys(tmp_path / "keys")
    os.chmod(keys / target, mode)
    with pytest.raises(SecurityError) as info:
        _configure(CurveKeys(keys), server=True)
    assert str(keys / target) in str(info.value) and f"{mode:04o}" in str(info.value)


def test_readable_but_not_writable_authorized_folder_and_public_keys_are_fine(tmp_path):
    keys = create_keys(tmp_path / "keys")
    os.chmod(keys / "authorized", 0o755)
    os.chmod(keys / "authorized" / "client.key", 0o644)
    _configure(CurveKeys(keys), server=True)


# ---- 3. the strategy node survives malformed measurement messages ----------------------------


_BAD_STRATEGY_MESSAGES = {
    "deep JSON": b"[" * 1000,
    "uav is a list": json.dumps({"uav": ["uav1"]}).encode(),
    "no t_s": json.dumps({"uav": "uav1", "type": "m", "rover": "r1"}).encode(),
    "t_s a string": json.dumps({"uav": "uav1", "type": "m", "t_s": "x", "rover": "r1"}).encode(),
    "t_s NaN": b'{"uav": "uav1", "type": "m", "t_s": NaN, "rover": "r1"}',
    "t_s beyond any pose": json.dumps({"uav": "uav1", "type": "m", "t_s": 1e300, "rover": "r1"}).encode(),
    "t_s a bool": json.dumps({"uav": "uav1", "type": "m", "t_s": True, "rover": "r1"}).encode(),
    "gap without lost_samples": json.dumps({"uav": "uav1", "type": "gap", "t_s": 0.5}).encode(),
    "gap lost_samples negative": json.dumps({"uav": "uav1", "type": "gap", "t_s": 0.5, "lost_samples": -1}).encode(),
    "power_db a string": json.dumps({"uav": "uav1", "type": "m", "t_s": 0.5, "rover": "r1", "locked": True,
                                     "power_db": "loud"}).encode(),
    "power_db overflowing": json.dumps({"uav": "uav1", "type": "m", "t_s": 0.5, "rover": "r1", "locked": True,
                                        "power_db": 1e300}).encode(),
    "quality_db infinite": b'{"uav": "uav1", "type": "m", "t_s": 0.5, "rover": "r1", "quality_db": Infinity}',
    "period NaN": b'{"uav": "uav1", "type": "m", "t_s": 0.5, "rover": "r1", "period": NaN}',
    "rover a list": json.dumps({"uav": "uav1", "type": "m", "t_s": 0.5, "rover": ["r1"]}).encode(),
    "unknown rover": json.dumps({"uav": "uav1", "type": "m", "t_s": 0.5, "rover": "nobody"}).encode(),
    "unknown type": json.dumps({"uav": "uav1", "type": "boom", "t_s": 0.5}).encode(),
    "done with NaN samples": b'{"uav": "uav1", "type": "done", "samples": NaN}',
    # under the node's 4 KiB message limit, yet beyond the float range
    "huge integer": b'{"uav": "uav1", "type": "m", "t_s": ' + b"9" * 4000 + b', "rover": "r1"}',
    "not UTF-8": b"\xff\xfe garbage",
}


@pytest.mark.parametrize("name", sorted(_BAD_STRATEGY_MESSAGES))
def test_the_strategy_refuses_each_malformed_message_with_value_error(name):
    from search.nodes.strategy import parse_measurement

    with pytest.raises(ValueError):
        parse_measurement(_BAD_STRATEGY_MESSAGES[name], {"uav1": None}, {"r1": None})


def test_the_strategy_takes_the_messages_a_receiver_node_sends():
    from search.nodes.strategy import parse_measurement

    uavs, rovers = {"uav1": None}, {"r1": None}
    m = {"type": "m", "uav": "uav1", "rover": "r1", "period": 3, "t_s": 0.25, "power_db": -50.0, "quality_db": None,
         "snr_db": None, "locked": True}
    assert parse_measurement(json.dumps(m).encode(), uavs, rovers) == m
    gap = {"type": "gap", "uav": "uav1", "t_s": 1.0, "lost_samples": 400}
    assert parse_measurement(json.dumps(gap).encode(), uavs, rovers) == gap
    done = {"type": "done", "uav": "uav1", "samples": 10, "lost_samples": 0, "overflows": 0}
    assert parse_measurement(json.dumps(done).encode(), uavs, rovers) == done
    assert parse_measurement(json.dumps({"type": "progress", "uav": "uav1", "samples": 5}).encode(), uavs,
                             rovers) is None


def _run_strategy(pull: str, poses: str, record: Path, messages: list[bytes], pose_messages: list[bytes]):
    """Run the strategy node (uav1, rover r1); send the poses, then *messages*; return (exit status, its log)."""
    log_path = record.with_suffix(".log")
    with open(log_path, "wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "search.nodes.strategy", "--pull", pull, "--poses", poses,
                                 "--uav", "uav1", "--rover", "r1", "--record", str(record)],
                                cwd=REPO, env=ENV, stderr=log, stdout=subprocess.DEVNULL)
    ctx = zmq.Context()
    to_poses, to_pull = ctx.socket(zmq.PUSH), ctx.socket(zmq.PUSH)
    try:
        for sock, addr in ((to_poses, poses), (to_pull, pull)):
            sock.linger = 5000
            sock.sndtimeo = 30_000
            sock.connect(addr)
        for raw in pose_messages:
            to_poses.send(raw)
        for raw in messages:
            to_pull.send(raw)
        deadline = time.monotonic() + 90
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        rc = proc.poll()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        to_poses.close(0)
        to_pull.close(0)
        ctx.term()
    return rc, log_path.read_text(errors="replace")


def _good_run() -> tuple[list[bytes], list[bytes]]:
    from channel.emulator_poses import pose_message
    from channel.geometry import Pose

    poses = [pose_message("uav1", Pose(0.0, 20.0, 30.0, 40.0), final=True, seq=0)]  # held for ever
    m = {"type": "m", "uav": "uav1", "rover": "r1", "period": 0, "t_s": 0.5, "power_db": -50.0, "quality_db": 10.0,
         "locked": True}
    done = {"type": "done", "uav": "uav1", "samples": 100, "lost_samples": 0, "overflows": 0}
    return poses, [json.dumps(m).encode(), json.dumps(done).encode()]


@pytest.mark.timeout(180)
def test_the_strategy_node_counts_malformed_messages_and_keeps_running(tmp_path):
    poses, good = _good_run()
    progress = json.dumps({"type": "progress", "uav": "uav1", "samples": 5}).encode()  # legal: nothing to do
    bad = [_BAD_STRATEGY_MESSAGES[k] for k in sorted(_BAD_STRATEGY_MESSAGES)]
    record = tmp_path / "record.jsonl"
    rc, err = _run_strategy(f"tcp://127.0.0.1:{_port()}", f"tcp://127.0.0.1:{_port()}", record,
                            [bad[0], progress, *bad[1:], *good], poses)
    assert rc == 0, err[-2000:]
    lines = [json.loads(ln) for ln in record.read_text().splitlines()]
    summary = lines[-1]
    assert summary["type"] == "summary"
    assert summary["bad_messages"] == len(bad) and summary["measurements"] == 1, summary
    assert [ln["t_s"] for ln in lines if ln["type"] == "measurement"] == [0.5]
    assert "bad message dropped" in err


# ---- 8. ipc socket files are removed by whoever bound them ----------------------------------


@pytest.mark.timeout(180)
def test_the_strategy_node_removes_its_ipc_socket_files():
    poses, good = _good_run()
    with tempfile.TemporaryDirectory(prefix="r10s") as d:
        pull, pose_path = Path(d) / "pull", Path(d) / "poses"
        rc, err = _run_strategy(f"ipc://{pull}", f"ipc://{pose_path}", Path(d) / "record.jsonl", good, poses)
        assert rc == 0, err[-2000:]
        assert not pull.exists() and not pose_path.exists(), sorted(os.listdir(d))


@pytest.mark.timeout(60)
def test_pose_input_removes_its_ipc_socket_file():
    from channel.emulator_poses import PoseInput

    with tempfile.TemporaryDirectory(prefix="r10p") as d:
        path = Path(d) / "poses"
        inp = PoseInput(f"ipc://{path}", "pull", {})
        assert stat.S_ISSOCK(path.lstat().st_mode)
        inp.close()
        assert not path.exists()


@pytest.mark.timeout(60)
def test_a_connecting_pose_input_leaves_the_binders_socket_file_alone():
    from channel.emulator_poses import PoseInput

    with tempfile.TemporaryDirectory(prefix="r10q") as d:
        path = Path(d) / "poses"
        ctx = zmq.Context()
        pub = ctx.socket(zmq.PUB)
        pub.linger = 0
        pub.bind(f"ipc://{path}")
        try:
            inp = PoseInput(f"ipc://{path}", "sub", {})
            inp.close()
            assert path.exists()  # not ours: the binder removes it
        finally:
            pub.close(0)
            ctx.term()


# ---- 4. the vehicle node answers malformed requests with an error ----------------------------


_BAD_VEHICLE_REQUESTS = [
    b"[" * 1000,                                   # RecursionError in the decoder
    json.dumps({"op": "goto", "args": [10 ** 400, 0, 10, 0]}).encode(),  # OverflowError in float()
    b'[{"a":' * 600,                              # nested 1200 deep, under the node's 4 KiB limit
    json.dumps({"op": "set_speed", "args": [10 ** 400]}).encode(),
    b'{"op": "goto", "args": [NaN, 0, 10, 0]}',    # would leave a state no pose can be sent of
    json.dumps({"op": "goto", "args": "1234"}).encode(),
    json.dumps({"op": "step", "dt_s": 0.03, "stamp_s": 10 ** 400}).encode(),
    json.dumps({"op": ["step"]}).encode(),
]


@pytest.mark.timeout(180)
@pytest.mark.parametrize("first", [0, 1], ids=["deep-json-first", "huge-int-first"])
def test_the_vehicle_node_answers_deep_json_and_huge_numbers_with_an_error_and_removes_its_ipc_file(first):
    requests = [_BAD_VEHICLE_REQUESTS[first], *(r for k, r in enumerate(_BAD_VEHICLE_REQUESTS) if k != first)]
    with tempfile.TemporaryDirectory(prefix="r10v") as d:
        rep_path = Path(d) / "rep"
        ctx = zmq.Context()
        sink = ctx.socket(zmq.PULL)
        sink.linger = 0
        push_addr = f"tcp://127.0.0.1:{_port()}"
        sink.bind(push_addr)
        log_path = Path(d) / "vehicle.log"
        with open(log_path, "wb") as log:
            proc = subprocess.Popen([sys.executable, "-m", "search.nodes.vehicle_server", "--rep",
                                     f"ipc://{rep_path}", "--push", push_addr], cwd=REPO, env=ENV, stderr=log,
                                    stdout=subprocess.DEVNULL)
        req = ctx.socket(zmq.REQ)
        req.linger = 0
        req.connect(f"ipc://{rep_path}")
        replies = []
        try:
            for raw in [*requests, json.dumps({"op": "step", "dt_s": 0.03}).encode(), b'{"op": "stop"}']:
                req.send(raw)
                deadline = time.monotonic() + 60
                while not req.poll(200):
                    assert proc.poll() is None, f"the vehicle node died of {raw[:40]!r}: " \
                                                f"{log_path.read_text(errors='replace')[-1500:]}"
                    assert time.monotonic() < deadline, "the vehicle node did not answer"
                replies.append(json.loads(req.recv()))
            rc = proc.wait(30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            req.close(0)
            sink.close(0)
            ctx.term()
        assert rc == 0
        assert all("error" in r for r in replies[:len(requests)]), replies
        assert "state" in replies[-2] and replies[-2]["state"]["t_s"] > 0  # a good step still works after them
        assert not rep_path.exists(), "the vehicle node left its ipc socket file behind"


# ---- 5. the process chain counts a deeply nested message as bad -------------------------------


@pytest.mark.timeout(60)
def test_the_process_chain_counts_deep_json_as_a_bad_message():
    from search.process_chain import ProcessChain

    ctx = zmq.Context()
    chain = ProcessChain.__new__(ProcessChain)  # _read/_handle need only these
    chain.gaps, chain.lost_samples, chain._consumed = [], 0, 0
    chain._meas = ctx.socket(zmq.PULL)
    push = ctx.socket(zmq.PUSH)
    try:
        chain._meas.bind("inproc://review10-chain")
        push.connect("inproc://review10-chain")
        for raw in (b"[" * 1000, b'{"a":' * 1000, json.dumps({"type": "progress", "samples": 7}).encode()):
            push.send(raw)
            assert chain._meas.poll(5000)
            msg = chain._read()
            if msg is not None:
                chain._handle(msg, [])
        assert chain.bad_messages == 2 and chain._consumed == 7
        assert "RecursionError" in chain.last_bad_message
    finally:
        push.close(0)
        chain._meas.close(0)
        ctx.term()


# ---- 6. ZMQ_MAXMSGSIZE holds per part, and the docs say so -----------------------------------


@pytest.mark.timeout(60)
def test_the_message_size_limit_is_per_part_and_documented_so():
    addr = f"tcp://127.0.0.1:{_port()}"
    receiver = StreamReceiver(addr, EndpointOptions(bind=True, max_samps=1000))  # parts of 8 KiB at most
    ctx = zmq.Context()
    peer = ctx.socket(zmq.DEALER)
    peer.linger = 0
    peer.connect(addr)
    try:
        # 8 parts of 6 KB each: 48 KB, six times the limit, yet each part is under it
        peer.send_multipart([b"\0" * 6000] * 8)
        deadline = time.monotonic() + 20
        while receiver.stats.bad_frames == 0 and time.monotonic() < deadline:
            receiver.recv_frame(0.2)
        assert receiver.stats.bad_frames == 1 and "8 parts" in receiver.stats.last_error  # delivered whole
    finally:
        peer.close(0)
        ctx.term()
        receiver.close()
    doc = (REPO / "docs" / "wire.md").read_text()
    validation = doc[doc.index("## Validation"):doc.index("## Test vectors")]
    assert "per part" in validation and "CURVE" in validation


# ---- 7. received samples are aligned to their size ----------------------------------------------


@pytest.mark.parametrize("fmt", [Format.FC32, Format.SC16])
@pytest.mark.parametrize("inline", [True, False], ids=["inline", "two-part"])
@pytest.mark.parametrize("shift", range(8))
def test_decode_parts_aligns_samples_of_a_misaligned_buffer(fmt, inline, shift, rng):
    n = 37
    if fmt == Format.FC32:
        x = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
        size = 8
    else:
        x = rng.integers(-32768, 32767, (n, 2)).astype(np.int16)
        size = 4
    header = FrameHeader(fmt=fmt, num_samps=n, flags=Flag.INLINE if inline else 0)
    parts = encode_frame(header, x)
    raw = bytes(parts[0]) if inline else x.tobytes()
    store = np.zeros(len(raw) + 16, np.uint8)  # numpy allocates it aligned: shift it by hand
    start = (-store.ctypes.data) % 16 + shift
    store[start:start + len(raw)] = np.frombuffer(raw, np.uint8)
    view = memoryview(store[start:start + len(raw)])
    got_header, got = decode_parts(view, None) if inline else decode_parts(parts[0], view)
    assert got_header.num_samps == n
    assert got.ctypes.data % size == 0, f"samples at address mod {size} = {got.ctypes.data % size}"
    assert got.dtype == x.dtype and got.shape == x.shape and np.array_equal(got, x)
    if not inline:
        assert not got.flags.writeable  # two-part: read-only, copied or not
    if shift % size == 0:
        offset = HEADER_SIZE if inline else 0
        assert got.ctypes.data == store.ctypes.data + start + offset  # aligned already: zero-copy


@pytest.mark.timeout(120)
@pytest.mark.parametrize("transport", ["tcp", "ipc"])
@pytest.mark.parametrize("spp, inline_bytes", [(3, 16384), (100, 16384), (100, 0), (4000, 16384)])
def test_received_samples_are_8_byte_aligned_over_tcp_and_ipc(transport, spp, inline_bytes):
    frames = 30
    with tempfile.TemporaryDirectory(prefix="r10a") as d:
        addr = f"tcp://127.0.0.1:{_port()}" if transport == "tcp" else f"ipc://{d}/a"
        sender = StreamSender(addr, EndpointOptions(bind=True, linger_ms=2000), spp=spp, inline_bytes=inline_bytes)
        receiver = StreamReceiver(addr, EndpointOptions(bind=False))
        x = np.arange(spp * frames, dtype=np.float32).astype(np.complex64)
        thread = threading.Thread(target=lambda: sender.send(x, eob=True, timeout_s=60))
        thread.start()
        got, misaligned = [], []
        try:
            while len(got) < frames:
                frame = receiver.recv_frame(30)
                assert frame is not None, "no frame within 30 s"
                samples = frame[1]
                if samples.ctypes.data % 8:
                    misaligned.append(samples.ctypes.data % 8)
                got.append(samples.copy())
        finally:
            thread.join(60)
            sender.close()
            receiver.close()
        assert not misaligned, f"{len(misaligned)} of {frames} frames misaligned (address mod 8: {misaligned})"
        assert np.array_equal(np.concatenate(got), x)
