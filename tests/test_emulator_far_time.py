"""The channel emulator with stream clocks far from 0 (UNIX time, a restarted emulator) and long
silences: no stored silence, a jump to UNIX time is a new timeline, poses at UNIX time, a full
track keeps the poses still ahead, and the IQ noise jitter follows the stream time."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
import zmq

import channel.emulator_poses as emulator_poses
from channel import Link, Pose, load_profile
from channel.emulator import NEW_TIMELINE_SAMPLES, Emulator, EmulatorConfig, RxSpec, TxSpec
from channel.emulator_io import TxInput
from channel.emulator_poses import MAX_POSE_LEAD_S, PoseInput, PoseTrackBuffer, parse_pose_message, pose_message
from channel.errors import InputError
from channel.propagation import free_space_gain_db
from sounder.config import SounderConfig
from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender

__all__: list[str] = []

pytestmark = pytest.mark.timeout(120)

RATE_HZ = 2e6
UNIX_S = 1.7e9


def _port() -> int:
    """A free loopback TCP port."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(profile: str = "testbed", block: int = 8192, poses_addr: str = "", rx_east_m: float = 100.0,
            vehicle: str = "") -> EmulatorConfig:
    tx = TxSpec("r0", f"tcp://127.0.0.1:{_port()}", Pose(0.0, 0.0, 0.0, 1.5))
    rx = RxSpec("u0", f"tcp://127.0.0.1:{_port()}", Pose(0.0, rx_east_m, 20.0, 40.0), vehicle=vehicle)
    return EmulatorConfig(profile=load_profile(profile), txs=[tx], rxs=[rx], block=block, seed=11,
                          rate_hz=RATE_HZ, poses_addr=poses_addr)


def _run(config: EmulatorConfig, bursts: list[tuple[int, np.ndarray]], before_stream=None,
         timeout_s: float = 20.0, expect: int | None = None) -> tuple[list, np.ndarray, Emulator]:
    """Feed *bursts* ``(tick, samples)`` (the last one with EOB) through an in-process emulator;
    return the receiver's frame headers, its *expect* samples (default: the bursts') and the
    (closed) emulator."""
    sender = StreamSender(config.txs[0].addr, EndpointOptions(bind=True), rate_hz=config.rate_hz, spp=config.block)
    emu = Emulator(config)
    thread = threading.Thread(target=emu.run, daemon=True)
    thread.start()
    receiver = StreamReceiver(config.rxs[0].addr, EndpointOptions(bind=False))
    receiver.start()
    try:
        if before_stream is not None:
            before_stream(emu)

        def feed() -> None:
            for k, (tick, x) in enumerate(bursts):
                sender.send(x, time_ticks=tick, sob=k == 0, eob=k == len(bursts) - 1, timeout_s=timeout_s)

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        total = sum(x.size for _, x in bursts) if expect is None else expect
        headers, out, got = [], [], 0
        while got < total:
            frame = receiver.recv_frame(timeout_s)
            assert frame is not None, f"timed out after {got} of {total} samples (emulator tick {emu.tick})"
            headers.append(frame[0])
            out.append(np.array(frame[1]))
            got += frame[1].shape[0]
        feeder.join(timeout_s)
        thread.join(timeout_s)
        return headers, np.concatenate(out), emu
    finally:
        emu.stopping = True
        thread.join(10)
        emu.close()
        receiver.close(0)
        sender.close(0)


def _frame_ticks(headers) -> list[int]:
    return [h.time_ticks for h in headers]


# ---- 1: silence is not stored, the emulator jumps over it ---------------------------------------------
def test_a_jump_to_unix_time_stores_no_silence() -> None:
    """TX from tick 0, then a timed burst at UNIX time: np.zeros(jump) asked for 24 PiB (MemoryError)."""
    addr = f"tcp://127.0.0.1:{_port()}"
    sender = StreamSender(addr, EndpointOptions(bind=True), rate_hz=RATE_HZ, spp=1000)
    inp = TxInput("r0", addr, EndpointOptions(bind=False, linger_ms=0), RATE_HZ, 1 << 20)
    far = int(UNIX_S * RATE_HZ)
    try:
        sender.send(np.ones(1000, np.complex64), sob=True, timeout_s=10.0)
        sender.send(np.full(1000, 2.0, np.complex64), time_ticks=far, eob=True, timeout_s=10.0)
        deadline = time.monotonic() + 10.0
        while inp.stats.frames < 2 and time.monotonic() < deadline:
            inp.poll(1 << 20)
            time.sleep(0.01)
        s = inp.stats
        assert (s.frames, s.samples, s.silence_samples, s.lost_samples) == (2, 2000, far - 1000, 0)
        assert inp.end_tick == far + 1000 and inp.ended
        assert inp.next_sample_tick(0) == 0 and inp.next_sample_tick(1000) == far
        np.testing.assert_array_equal(inp.take(0, 1500), np.r_[np.ones(1000), np.zeros(500)].astype(np.complex64))
        with pytest.raises(InputError, match=f"TX r0: cannot skip to tick {far + 1}"):
            inp.skip_to(far + 1, 1500)  # would pass a held sample
        inp.skip_to(far, 1500)
        np.testing.assert_array_equal(inp.take(far, 1000), np.full(1000, 2.0, np.complex64))
    finally:
        inp.close()
        sender.close(0)


def test_a_silence_of_ten_blocks_is_sent_as_blocks_without_being_stored() -> None:
    """Below the new-timeline bound a silence goes out as blocks (the channel's noise through it),
    as before, but nothing of it is stored: 16 blocks, contiguous ticks, no skip."""
    config = _config()
    b = config.block
    rng = np.random.default_rng(3)
    x = (rng.standard_normal(6 * b) * 0.3).astype(np.complex64)
    gap_tick = 3 * b + 10 * b
    headers, y, emu = _run(config, [(0, x[:3 * b]), (gap_tick, x[3 * b:])], expect=16 * b)
    assert y.size == 16 * b and np.isfinite(y).all()
    assert _frame_ticks(headers) == [k * b for k in range(16)]
    st = emu.stats()
    assert (st["blocks"], st["silence_skips"], st["silence_skipped_samples"], st["new_timelines"]) == (16, 0, 0, 0)
    assert st["finished"] and st["tx"]["r0"]["silence_samples"] == 10 * b
    assert np.std(y[3 * b:13 * b]) > 0  # the channel's thermal noise, not zeros


def test_a_jump_to_unix_time_is_a_new_timeline_as_an_emulator_started_there() -> None:
    """The old emulator died of MemoryError; now the second burst comes out at its UNIX time,
    bit for bit what an emulator started there gives (links started again, same seeds)."""
    config = _config()
    b = config.block
    rng = np.random.default_rng(4)
    x = (rng.standard_normal(6 * b) * 0.3 + 1j * rng.standard_normal(6 * b) * 0.3).astype(np.complex64)
    far = int(UNIX_S * RATE_HZ) // b * b
    assert far - 3 * b > NEW_TIMELINE_SAMPLES
    headers, y, emu = _run(config, [(0, x[:3 * b]), (far, x[3 * b:])])
    assert _frame_ticks(headers) == [k * b for k in range(3)] + [far + k * b for k in range(3)]
    st = emu.stats()
    assert (st["blocks"], st["silence_skips"], st["new_timelines"]) == (6, 1, 1) and st["finished"]
    _, y_far, _ = _run(_config(), [(far, x[3 * b:])])
    np.testing.assert_array_equal(y[3 * b:], y_far)
    _, y_near, _ = _run(_config(), [(0, x[:3 * b])])
    np.testing.assert_array_equal(y[:3 * b], y_near)


# ---- 2, 3: poses on a clock far from 0 ----------------------------------------------------------------
def test_pose_times_at_unix_time_parse_and_out_of_range_ones_name_t_s() -> None:
    """'t_s' was checked against the 1e6 m position limit: 1.7e9 s was a bad message."""
    pose = Pose(UNIX_S + 0.25, 10.0, -5.0, 40.0)
    assert parse_pose_message(pose_message("uav1", pose))[1] == pose
    for t_s in (-1.0, 2e10):
        raw = pose_message("uav1", Pose(0.0, 0.0, 0.0, 0.0)).replace(b'"t_s": 0.0', f'"t_s": {t_s}'.encode())
        with pytest.raises(InputError, match="'t_s'"):
            parse_pose_message(raw)


@pytest.mark.parametrize("t0_s", [120.0, UNIX_S])
def test_lockstep_with_stream_and_poses_far_from_zero_uses_the_poses(t0_s: float) -> None:
    """Poses at T0 > 60 s sent before the stream were all refused as 'ahead' (lead from t = 0)
    and the lockstep emulator waited for poses for ever; at UNIX time they were 'bad'."""
    pa = f"tcp://127.0.0.1:{_port()}"
    config = _config("free", block=10000, poses_addr=pa, rx_east_m=100.0, vehicle="uav1")
    ctx = zmq.Context()
    push = ctx.socket(zmq.PUSH)
    push.linger = 0
    push.connect(pa)

    def send_poses(emu: Emulator) -> None:
        for k, dt in enumerate((0.0, 0.005, 0.01)):
            push.send(pose_message("uav1", Pose(t0_s + dt, 400.0, 0.0, 1.5), final=k == 2, seq=k))
        deadline = time.monotonic() + 10.0
        while emu.poses.stats.received + emu.poses.stats.ahead + emu.poses.stats.bad < 3 \
                and time.monotonic() < deadline:
            time.sleep(0.01)

    try:
        tick0 = int(round(t0_s * RATE_HZ))
        _, y, emu = _run(config, [(tick0, np.ones(20000, np.complex64))], before_stream=send_poses, timeout_s=5.0)
    finally:
        push.close(0)
        ctx.term()
    s = emu.poses.stats
    assert (s.received, s.ahead, s.bad, s.full) == (3, 0, 0, 0)
    # at the poses' 400 m, not the command line's 100 m
    assert 20 * np.log10(np.abs(y).mean()) == pytest.approx(free_space_gain_db(np.array([400.0]), 3.4e9)[0], abs=0.05)
    # the emulator's time is the reference of the lead check now
    track = emu.tracks["u0"]
    assert track.now_s >= t0_s and not track.add(Pose(t0_s + 10 * MAX_POSE_LEAD_S, 0.0, 0.0, 0.0))


def test_a_track_that_knows_no_time_yet_takes_a_far_first_pose() -> None:
    """The emulator's tracks: the command line's t_s = 0 is no time; a standalone track's is."""
    far = Pose(UNIX_S, 1.0, 2.0, 3.0)
    track = PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 0.0), initial_is_time=False)
    assert track.add(far) and track.horizon_s == UNIX_S and track.ahead == 0
    assert not track.add(Pose(UNIX_S + 2 * MAX_POSE_LEAD_S, 0.0, 0.0, 0.0)) and track.ahead == 1
    assert not PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 0.0)).add(far)  # t_s = 0 known: still refused


# ---- 4: a full track keeps the poses still ahead -----------------------------------------------------
def _pose(k: int) -> Pose:
    return Pose(0.05 * k, 0.4 * k, 0.0, 40.0)


def test_a_full_track_refuses_new_poses_instead_of_dropping_ones_still_ahead(monkeypatch) -> None:
    """Past MAX_TRACK_POSES the oldest half was deleted though the emulator had not reached it."""
    monkeypatch.setattr(emulator_poses, "MAX_TRACK_POSES", 40)
    track = PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 40.0))
    results = [track.add(_pose(k), seq=k) for k in range(50)]
    # 40 refused, its number left open; 41-49 wait behind it (numbered poses in any order)
    assert results == [True] * 40 + [False] + [True] * 9
    assert (track.full, track.next_seq, len(track.times), track.non_monotonic) == (1, 40, 40, 0)
    assert track.horizon_s == _pose(39).t_s
    track.forget_before(0.0)  # the emulator's first block
    assert track.at(1.0).east_m == pytest.approx(_pose(20).east_m)  # t = 1 s, not a pose 1 s later
    # once the emulator has passed poses, the re-sent pose fills its number, and those behind it follow
    track.forget_before(_pose(15).t_s)
    assert track.add(_pose(40), seq=40)
    assert track.next_seq == 50 and track.times[0] == _pose(15).t_s and track.times[-1] == _pose(49).t_s
    # unnumbered poses: the same, refused and counted
    plain = PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 40.0))
    assert [plain.add(_pose(k)) for k in range(42)] == [True] * 40 + [False] * 2 and plain.full == 2


def test_pose_input_reports_full_refusals_in_its_stats(monkeypatch) -> None:
    """The refusals show in the stats JSON (``full``), not as stale, and name the track."""
    monkeypatch.setattr(emulator_poses, "MAX_TRACK_POSES", 30)
    addr = f"tcp://127.0.0.1:{_port()}"
    track = PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 40.0))
    inp = PoseInput(addr, "pull", {"uav1": track})
    ctx = zmq.Context()
    push = ctx.socket(zmq.PUSH)
    push.linger = 0
    try:
        push.connect(addr)
        for k in range(35):
            push.send(pose_message("uav1", _pose(k), seq=k))
        deadline = time.monotonic() + 10.0
        s = inp.stats
        while s.received + s.full + s.stale < 35 and time.monotonic() < deadline:  # each pose counted once
            inp.socket.poll(100)
            inp.drain()
        # seq 30 refused (its number open), 31-34 accepted to wait behind it
        assert (s.received, s.full, s.stale, s.ahead, s.bad) == (34, 1, 0, 0, 0)
        assert "uav1" in s.last_error and "full" in s.last_error
        assert track.next_seq == 30
    finally:
        push.close(0)
        ctx.term()
        inp.close()


# ---- 5: the IQ noise jitter follows the stream time ----------------------------------------------------
def _noise_only_profile():
    return load_profile("testbed").replace(dropout={"rate_hz": 0.0, "rate_per_mps": 0.0},
                                           receiver={"track_level_db": -200.0, "overhead_elevation_deg": (),
                                                     "overhead_unlock": ()})


def _period_levels_db(link: Link, t0_s: float, n_periods: int) -> tuple[np.ndarray, np.ndarray]:
    """Silence in at *t0_s*: the IQ noise level per sounder period above nominal, and what
    ``noise_jitter_db`` (measure's) says for those periods."""
    s = SounderConfig()
    n = s.period_samples
    x = np.zeros(n * n_periods, np.complex64)
    y = link.apply_iq(x, Pose(t0_s, 50.0, 0.0, 40.0), Pose(t0_s + x.size / s.sample_rate_hz, 50.0, 0.0, 40.0))
    got = 10 * np.log10(np.mean(np.abs(y.reshape(n_periods, n)) ** 2, axis=1)) - link.iq_noise_db
    return got, link.noise_jitter_db(t0_s + (np.arange(n_periods) + 0.5) * s.period_s)


@pytest.mark.parametrize("use_kernels", [True, False])
def test_iq_noise_jitter_at_unix_time_is_the_jitter_measure_reads(use_kernels: bool) -> None:
    """The jitter period came from the sample counter (0 at the first block): 19.7 dB apart at 1.7e9 s."""
    period_s = SounderConfig().period_s
    t0_s = UNIX_S // period_s * period_s + 3 * period_s  # on a period boundary
    link = Link(_noise_only_profile(), Pose(0.0, 0.0, 0.0, 1.5), np.random.default_rng(5))
    link.use_kernels = use_kernels
    got, want = _period_levels_db(link, t0_s, 6)
    assert np.ptp(want) > 3.0  # the check has teeth: the jitter changes period to period
    np.testing.assert_allclose(got, want, atol=0.2)


@pytest.mark.parametrize("use_kernels", [True, False])
def test_after_a_gap_in_the_block_times_the_jitter_is_placed_on_the_new_block_time(use_kernels: bool) -> None:
    """A link used at t = 0, then 100 periods later (its blocks not contiguous): the jitter
    follows the new block's stream time, not the sample counter."""
    period_s = SounderConfig().period_s
    link = Link(_noise_only_profile(), Pose(0.0, 0.0, 0.0, 1.5), np.random.default_rng(6))
    link.use_kernels = use_kernels
    _period_levels_db(link, 0.0, 2)
    got, want = _period_levels_db(link, 100 * period_s, 6)
    np.testing.assert_allclose(got, want, atol=0.2)


def test_a_realtime_emulator_paces_from_the_new_timeline() -> None:
    """Realtime: after a jump to UNIX time the outputs' pacing starts again at the new tick (it
    had slept for the 1.7e9 s in between, deaf to SIGTERM)."""
    b = 8192
    tx = TxSpec("r0", f"tcp://127.0.0.1:{_port()}", Pose(0.0, 0.0, 0.0, 1.5))
    rx = RxSpec("u0", f"tcp://127.0.0.1:{_port()}", Pose(0.0, 100.0, 20.0, 40.0))
    config = EmulatorConfig(profile=load_profile("testbed"), txs=[tx], rxs=[rx], block=b, seed=1, rate_hz=RATE_HZ,
                            clock="realtime")
    sender = StreamSender(tx.addr, EndpointOptions(bind=True, clock="realtime"), rate_hz=RATE_HZ, spp=b)
    emu = Emulator(config)
    thread = threading.Thread(target=emu.run, daemon=True)
    thread.start()
    receiver = StreamReceiver(rx.addr, EndpointOptions(bind=False, clock="realtime"))
    receiver.start()
    far = int(UNIX_S * RATE_HZ) // b * b
    try:
        x = np.full(3 * b, 0.3, np.complex64)
        sender.send(x, time_ticks=0, sob=True)
        sender.anchor_pacing(far)  # what TXStreamer does after set_time_now
        sender.send(x, time_ticks=far, eob=True)
        ticks: list[int] = []
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and (not ticks or ticks[-1] < far + 2 * b):
            frame = receiver.recv_frame(0.5)
            if frame is not None:
                ticks.append(frame[0].time_ticks)
        assert [t for t in ticks if t >= far][:3] == [far, far + b, far + 2 * b], ticks
        assert emu.new_timelines == 1
    finally:
        emu.stopping = True
        thread.join(10)
        assert not thread.is_alive(), "the emulator did not stop"
        emu.close()
        receiver.close(0)
        sender.close(0)


def test_a_new_timeline_drops_what_a_transmitter_sent_before_the_emulator_started() -> None:
    """Two transmitters: one sent its whole burst at tick 0 before the emulator placed its first
    tick at the other's UNIX time; the skip searched from tick -2^62, found that old sample and
    the emulator exited with status 1."""
    config = _config()
    b = config.block
    far = int(UNIX_S * RATE_HZ) // b * b
    a = TxInput("a", f"tcp://127.0.0.1:{_port()}", EndpointOptions(bind=False, linger_ms=0), RATE_HZ, 1 << 20)
    try:
        a._chunks.append((0, np.ones(1000, np.complex64)))  # held, before the emulator's first tick
        a.end_tick, a.first_tick = 1000, 0
        a.skip_to(far + (1 << 27), far)
        assert not a._chunks and a.consumed_tick == far + (1 << 27)
        a._chunks.append((far + 5, np.ones(10, np.complex64)))
        with pytest.raises(InputError, match="a sample is held at tick"):
            a.skip_to(far + (1 << 28), far)  # a real sample inside the silence is still an error
    finally:
        a.close()


def test_a_gap_on_the_first_frame_is_counted_as_lost() -> None:
    """A transmitter whose clock ran before the emulator connected sends its first frame with
    GAP and the count it could not send: counted, not ignored (the 600-s soak lost 131,072 such
    samples in no counter)."""
    addr = f"tcp://127.0.0.1:{_port()}"
    sender = StreamSender(addr, EndpointOptions(bind=True), rate_hz=RATE_HZ, spp=1000)
    inp = TxInput("r0", addr, EndpointOptions(bind=False, linger_ms=0), RATE_HZ, 1 << 20)
    try:
        sender._pending_lost = 5000  # what a realtime sender with no peer dropped (vusrp's own count)
        sender.send(np.ones(1000, np.complex64), time_ticks=5000, sob=True, timeout_s=10.0)
        deadline = time.monotonic() + 10.0
        while inp.stats.frames < 1 and time.monotonic() < deadline:
            inp.poll(1 << 20)
            time.sleep(0.01)
        s = inp.stats
        assert (s.frames, s.samples, s.lost_samples, s.silence_samples) == (1, 1000, 5000, 0)
        assert inp.first_tick == 5000
    finally:
        inp.close()
        sender.close(0)
