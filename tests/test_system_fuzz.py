"""Bad input against a live emulator process: >= 10,000 malformed wire frames and 1,000 bad poses.

``tests/test_vusrp_wire.py`` fuzzes ``decode_frame`` itself; this file aims the same kind of
garbage at a running ``foxhunt channel serve`` over real sockets (posing as its transmitter and
as a vehicle): the process must not crash, its counters must count every bad message exactly,
and good frames sent after the bad ones must still flow through to the receiver.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import zmq
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from vusrp.endpoint import EndpointOptions, StreamReceiver
from vusrp.errors import FrameError
from vusrp.wire import HEADER, HEADER_SIZE, MAGIC, Flag, Format, FrameHeader, Kind, decode_frame

pytestmark = pytest.mark.timeout(240)

N_FRAMES = 10_000
N_POSES = 1_000
RATE_HZ = 2e6
BATCH = 10


def _port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _header(**kw) -> bytes:
    f = dict(magic=MAGIC, version=1, kind=0, fmt=1, flags=0, stream_id=0, num_samps=4, seq=0, ticks=0, lost=0,
             rate=RATE_HZ, freq=3.4e9)
    f.update(kw)
    return HEADER.pack(f["magic"], f["version"], f["kind"], f["fmt"], f["flags"], f["stream_id"], f["num_samps"],
                       f["seq"], f["ticks"], f["lost"], f["rate"], f["freq"])


_u8 = st.integers(0, 255)
_u32 = st.integers(0, 2 ** 32 - 1)
_mutations = st.one_of(
    st.builds(lambda v: {"version": v}, _u8.filter(lambda v: v != 1)),
    st.builds(lambda m: {"magic": m}, st.binary(min_size=4, max_size=4).filter(lambda m: m != MAGIC)),
    st.builds(lambda k: {"kind": k}, st.integers(2, 255)),
    st.builds(lambda f: {"fmt": f}, _u8.filter(lambda f: f not in (1, 2))),
    st.builds(lambda f: {"flags": f}, st.integers(8, 255)),
    st.builds(lambda r: {"rate": r}, st.sampled_from([0.0, -2e6, math.inf, -math.inf, math.nan])),
    st.builds(lambda r: {"freq": r}, st.sampled_from([math.inf, -math.inf, math.nan])),
    st.builds(lambda n: {"lost": n}, st.integers(1, 2 ** 64 - 1)),
    st.builds(lambda n: {"num_samps": n}, st.integers(2 ** 21 + 1, 2 ** 32 - 1)),  # huge counts
)


@st.composite
def malformed(draw) -> list[bytes]:
    """One message that the wire codec must reject (checked locally before it is sent)."""
    choice = draw(st.integers(0, 4))
    if choice == 0:  # one bad field in an otherwise good header
        parts = [_header(**draw(_mutations)), bytes(32)]
    elif choice == 1:  # truncated or extended header
        raw = _header()
        cut = draw(st.integers(0, HEADER_SIZE + 16).filter(lambda n: n != HEADER_SIZE))
        parts = [(raw + bytes(16))[:cut], bytes(32)]
    elif choice == 2:  # sample part not num_samps x sample size
        n = draw(st.integers(0, 64))
        fmt = draw(st.sampled_from([1, 2]))
        size = n * (8 if fmt == 1 else 4)
        body = draw(st.integers(0, size + 64).filter(lambda b: b != size))
        parts = [_header(num_samps=n, fmt=fmt), bytes(body)]
    elif choice == 3:  # wrong number of parts, or a CREDIT sent to a receiver
        parts = draw(st.sampled_from([
            [_header()], [_header(), bytes(32), bytes(8)], [_header(kind=1, num_samps=100)],
            [_header(kind=1), bytes(8)]]))
    else:  # arbitrary bytes
        parts = draw(st.lists(st.binary(max_size=120), min_size=1, max_size=3))
    try:
        header, _ = decode_frame(parts, 1 << 21)
        if header.kind == Kind.DATA:
            from hypothesis import assume

            assume(False)  # a valid data frame by chance: not garbage
    except FrameError:
        pass
    return parts


def test_ten_thousand_malformed_frames_and_bad_poses_against_a_live_emulator(tmp_path):
    tx_addr, rx_addr, poses_addr = (f"tcp://127.0.0.1:{_port()}" for _ in range(3))
    stats_path = tmp_path / "stats.json"
    ctx = zmq.Context()
    attacker = ctx.socket(zmq.DEALER)  # poses as the transmitter: the emulator connects to it
    attacker.linger = 0
    attacker.sndhwm = 0
    attacker.bind(tx_addr)
    vehicle = ctx.socket(zmq.PUSH)
    vehicle.linger = 0
    vehicle.sndhwm = 0
    vehicle.connect(poses_addr)
    with open(tmp_path / "channel.err", "w") as err:
        emulator = subprocess.Popen(
            [sys.executable, "-m", "channel", "serve", "--profile", "free", "--tx", f"name=fuzz,addr={tx_addr}",
             "--rx", f"name=uav1,addr={rx_addr},vehicle=uav1,up=40", "--poses", poses_addr, "--stats",
             str(stats_path)], stdout=subprocess.DEVNULL, stderr=err)
    receiver = StreamReceiver(rx_addr, EndpointOptions(bind=False))
    sent = {"frames": 0, "poses": 0}
    try:
        receiver.start()

        # ten frames per example: hypothesis' per-example overhead would dominate otherwise
        @settings(max_examples=N_FRAMES // BATCH, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck), phases=[Phase.generate])
        @given(st.lists(malformed(), min_size=BATCH, max_size=BATCH))
        def send_frame(batch):
            for parts in batch:
                attacker.send_multipart(parts)
                sent["frames"] += 1

        send_frame()

        bad_pose = st.one_of(
            st.binary(max_size=200),
            st.builds(lambda d: json.dumps(d).encode(), st.dictionaries(st.text(max_size=8), st.integers(), max_size=4)),
            st.builds(lambda v: json.dumps({"vehicle": "uav1", "t_s": 0, "east_m": v, "north_m": 0,
                                            "up_m": 0}).encode(), st.one_of(st.text(max_size=5), st.just(1e300))),
        )

        @settings(max_examples=N_POSES // BATCH, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck), phases=[Phase.generate])
        @given(st.lists(bad_pose, min_size=BATCH, max_size=BATCH))
        def send_pose(batch):
            from channel.emulator_poses import parse_pose_message
            from channel.errors import InputError

            for raw in batch:
                try:
                    parse_pose_message(raw)
                    continue  # valid by chance: not sent
                except InputError:
                    pass
                vehicle.send(raw)
                sent["poses"] += 1

        send_pose()
        assert sent["frames"] >= N_FRAMES * 0.99 and sent["poses"] >= N_POSES * 0.9
        # now the good stuff: a final pose, then a real stream (two frames, SOB ... EOB)
        from channel import Pose
        from channel.emulator_poses import pose_message

        vehicle.send(pose_message("uav1", Pose(0.0, 0.0, 0.0, 40.0), final=True))
        x = (np.exp(1j * np.arange(20000) * 0.01) * 0.5).astype(np.complex64)
        good = [FrameHeader(Kind.DATA, Format.FC32, Flag.SOB, 0, 10000, 0, 0, 0, RATE_HZ, 3.4e9),
                FrameHeader(Kind.DATA, Format.FC32, Flag.EOB, 0, 10000, 1, 10000, 0, RATE_HZ, 3.4e9)]
        for h, chunk in zip(good, (x[:10000], x[10000:])):
            attacker.send_multipart([h.pack(), chunk.tobytes()])
        got = []
        total = 0
        while total < 20000:
            frame = receiver.recv_frame(60.0)
            assert frame is not None, "good frames after the bad ones did not come through"
            got.append(np.array(frame[1]))
            total += frame[1].shape[0]
        assert emulator.wait(60) == 0, (tmp_path / "channel.err").read_text()[-2000:]
    finally:
        receiver.close(0)
        if emulator.poll() is None:
            emulator.kill()
            emulator.wait()
        attacker.close()
        vehicle.close()
        ctx.term()
    y = np.concatenate(got)
    # free space at 40 m: the good samples came through with the right gain (the channel still works)
    from channel.propagation import free_space_gain_db

    gain_db = float(free_space_gain_db(np.array([40.0]), 3.4e9)[0])
    np.testing.assert_allclose(20 * np.log10(np.abs(y) / 0.5), gain_db, atol=0.01)
    stats = json.loads(stats_path.read_text())
    assert stats["tx"]["fuzz"]["bad_frames"] == sent["frames"]  # every one counted, none crashed it
    assert stats["tx"]["fuzz"]["samples"] == 20000
    assert stats["poses"]["bad"] == sent["poses"]
    assert stats["finished"]
