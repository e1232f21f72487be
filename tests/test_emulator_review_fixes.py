"""Review fixes of the channel emulator: far-future and out-of-order poses, skipped samples."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
import zmq

from channel.emulator_io import TxInput
from channel.emulator_poses import MAX_POSE_LEAD_S, PoseInput, PoseTrackBuffer, pose_message
from channel.geometry import Pose
from vusrp.endpoint import EndpointOptions, StreamSender

__all__: list[str] = []

pytestmark = pytest.mark.timeout(60)


def _port() -> int:
    """A free loopback TCP port."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_one_far_future_pose_is_refused_and_does_not_poison_the_track() -> None:
    """A stray pose far ahead must not move the horizon and make every real pose stale."""
    track = PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 40.0))
    assert not track.add(Pose(1e7, 1e6, 0.0, 40.0))
    assert track.add(Pose(0.1, 5.0, 0.0, 40.0)) and track.add(Pose(0.2, 6.0, 0.0, 40.0))
    assert track.horizon_s == pytest.approx(0.2) and track.at(1.0).east_m == pytest.approx(6.0)
    assert track.ahead == 1
    # the lead is measured from the newest pose and from the emulator's current time
    assert track.add(Pose(0.2 + MAX_POSE_LEAD_S, 7.0, 0.0, 40.0))
    track.forget_before(500.0)
    assert track.add(Pose(500.0 + MAX_POSE_LEAD_S, 8.0, 0.0, 40.0))
    assert not track.add(Pose(600.0 + 2 * MAX_POSE_LEAD_S, 9.0, 0.0, 40.0))
    # numbered: the far pose is refused without taking its number, so a re-send can fill it
    track = PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 40.0))
    assert track.add(Pose(0.0, 1.0, 0.0, 40.0), seq=0)
    assert not track.add(Pose(1e7, 1e6, 0.0, 40.0), seq=1)
    assert track.next_seq == 1
    assert track.add(Pose(0.1, 2.0, 0.0, 40.0), seq=1) and track.horizon_s == pytest.approx(0.1)


def test_a_numbered_pose_going_back_in_time_is_refused_and_counted() -> None:
    """seq 1 earlier than seq 0 was stored nowhere while add said True."""
    track = PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 40.0))
    assert track.add(Pose(5.0, 1.0, 0.0, 40.0), seq=0)
    assert not track.add(Pose(1.0, 2.0, 0.0, 40.0), seq=1)
    assert track.next_seq == 2 and track.times == [5.0] and track.non_monotonic == 1
    # one that waited behind a hole and turns out to go back is counted when it is reached
    assert track.add(Pose(2.0, 3.0, 0.0, 40.0), seq=3)
    assert track.add(Pose(6.0, 4.0, 0.0, 40.0), seq=2)
    assert track.times == [5.0, 6.0] and track.next_seq == 4 and track.non_monotonic == 2


def test_pose_input_counts_refused_poses_in_its_stats() -> None:
    """Every refused pose shows in the stats JSON: ``ahead`` and ``stale``."""
    addr = f"tcp://127.0.0.1:{_port()}"
    track = PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 40.0))
    inp = PoseInput(addr, "pull", {"uav1": track})
    ctx = zmq.Context()
    push = ctx.socket(zmq.PUSH)
    push.linger = 0
    try:
        push.connect(addr)
        push.send(pose_message("uav1", Pose(0.0, 1.0, 0.0, 40.0), seq=0))
        push.send(pose_message("uav1", Pose(9e5, 1e5, 0.0, 40.0), seq=1))  # too far ahead (wire max 1e6)
        push.send(pose_message("uav1", Pose(0.1, 2.0, 0.0, 40.0), seq=1))
        push.send(pose_message("uav1", Pose(0.05, 3.0, 0.0, 40.0), seq=2))  # back in time
        deadline = time.monotonic() + 10.0
        s = inp.stats
        while s.received + s.stale + s.ahead < 4 and time.monotonic() < deadline:
            inp.socket.poll(100)
            inp.drain()
        assert (s.received, s.ahead, s.stale, s.bad) == (2, 1, 1, 0)
        assert track.horizon_s == pytest.approx(0.1)
    finally:
        push.close(0)
        ctx.term()
        inp.close()


def test_samples_of_a_frame_back_in_time_are_counted_as_skipped() -> None:
    """A restarted transmitter's samples before the old end tick were dropped uncounted."""
    addr = f"tcp://127.0.0.1:{_port()}"
    sender = StreamSender(addr, EndpointOptions(bind=True), rate_hz=1e6, spp=4096)
    inp = TxInput("r1", addr, EndpointOptions(bind=False), 1e6, 1 << 16)
    frames = [(0, 1000), (200, 500), (900, 300)]  # second: wholly before tick 1000; third: 100 overlap

    def feed() -> None:
        for tick, n in frames:
            sender.send(np.ones(n, np.complex64), time_ticks=tick, timeout_s=10.0)

    feeder = threading.Thread(target=feed, daemon=True)
    try:
        feeder.start()
        deadline = time.monotonic() + 10.0
        s = inp.stats
        while s.frames + s.resyncs < len(frames) and time.monotonic() < deadline:
            inp.poll(1 << 20)
            time.sleep(0.01)
        feeder.join(10)
        assert (s.frames, s.resyncs) == (2, 1)
        assert s.samples == 1200 and s.skipped_samples == 600 and s.lost_samples == 0
        # every sample sent is accounted for
        assert s.samples + s.skipped_samples == sum(n for _, n in frames)
        assert inp.end_tick == 1200
    finally:
        inp.close()
        sender.close(0)
