"""Review 9 of the channel emulator: each test failed on the code before its fix.

Bad poses that crashed or cut the pose input, a returning lockstep receiver without ``GAP``,
realtime held to one block per ``--slack`` by one silent transmitter, samples behind the tick
dropped uncounted, upstream loss counted from the time jump, transmitters' frequencies ignored,
``--stats`` paths, ``rx.frames``, unknown vehicles, SIGTERM, initial poses, ``--max-seconds``.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest
import zmq

from channel import Pose, load_profile
from channel.emulator import Emulator, EmulatorConfig, RxSpec, TxSpec, build_parser, config_from_args
from channel.emulator import main as emulator_main
from channel.emulator_io import RxOutput, TxInput
from channel.emulator_poses import MAX_POSE_BYTES, PoseInput, PoseTrackBuffer, parse_pose_message, pose_message
from channel.errors import ConfigError, InputError
from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender
from vusrp.wire import Flag, FrameHeader, encode_frame

__all__: list[str] = []

pytestmark = pytest.mark.timeout(120)

RATE_HZ = 2.048e6  # 62.5 Hz FFT bins at 32768 samples: the test tones fall on bins


def _addr() -> str:
    """A free loopback TCP address."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def _unit_gain_profile(tmp_path: Path):
    """No path loss, no noise, nothing random: the output is the transmitted samples."""
    path = tmp_path / "unit.toml"
    path.write_text('[profile]\nname = "unit"\n[link]\nfree_space = false\niq_scale_db = 0.0\n')
    return load_profile(str(path))


def _wait(cond, timeout_s: float = 10.0, poll=None) -> bool:
    """Call *poll* until *cond()* holds or *timeout_s* passes; return *cond()*."""
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        if poll is not None:
            poll()
        time.sleep(0.005)
    return cond()


class _Pusher:
    """A PUSH socket towards a PoseInput."""

    def __init__(self, addr: str) -> None:
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.PUSH)
        self.sock.linger = 0
        self.sock.connect(addr)

    def close(self) -> None:
        self.sock.close(0)
        self.ctx.term()


def _run(emu: Emulator) -> threading.Thread:
    thread = threading.Thread(target=emu.run, daemon=True)
    thread.start()
    return thread


def _collect(rx: StreamReceiver, timeout_s: float = 15.0) -> list[tuple[FrameHeader, np.ndarray]]:
    """Every frame up to and with the first EOB."""
    frames = []
    while True:
        got = rx.recv_frame(timeout_s)
        assert got is not None, f"no EOB after {len(frames)} frames"
        frames.append((got[0], np.array(got[1])))
        if got[0].flags & Flag.EOB:
            return frames


# ---- 1: a pose with an integer beyond the float range ------------------------------------------

def _shut_down(feeders, emu, thread, receiver, senders) -> None:
    """Join the feeder threads, stop and close the emulator, close the endpoints."""
    for f in feeders:
        f.join(10)
    emu.stopping = True
    thread.join(10)
    emu.close()
    receiver.close(0)
    for s in senders:
        s.close(0)


def _sender_and_input() -> tuple[StreamSender, TxInput]:
    """A 1 MS/s transmitter endpoint and the emulator's input that reads it, over a fresh address."""
    addr = _addr()
    return (StreamSender(addr, EndpointOptions(bind=True), rate_hz=1e6, spp=4096),
            TxInput("r1", addr, EndpointOptions(bind=False), 1e6, 1 << 16))

def test_a_pose_with_a_huge_integer_is_counted_as_bad_and_the_input_goes_on() -> None:
    """``math.isfinite(10**400)`` raised OverflowError through drain(): the emulator died."""
    raw = ('{"vehicle":"uav1","t_s":0,"east_m":1' + "0" * 400 + ',"north_m":0,"up_m":0}').encode()
    with pytest.raises(InputError, match="east_m"):
        parse_pose_message(raw)
    addr = _addr()
    inp = PoseInput(addr, "pull", {"uav1": PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 0.0))})
    push = _Pusher(addr)
    try:
        push.sock.send(raw)
        push.sock.send(pose_message("uav1", Pose(0.5, 1.0, 2.0, 3.0)))
        s = inp.stats
        assert _wait(lambda: s.bad + s.received >= 2, poll=inp.drain)
        assert (s.bad, s.received) == (1, 1) and "digits" in s.last_error
    finally:
        push.close()
        inp.close()


# ---- 2: a lockstep receiver that comes back ---------------------------------------------------
def test_a_returning_lockstep_receiver_gets_gap_with_the_exact_count() -> None:
    """The lockstep send wrote lost_samps=0 and never read the pending loss: no GAP at all."""
    blk = 1024
    addr = _addr()
    out = RxOutput("u0", addr, EndpointOptions(bind=True, linger_ms=0), 1e6, blk, timeout_s=0.3)
    rx = StreamReceiver(addr, EndpointOptions(bind=False), window=2 * blk)
    try:
        rx.start()
        assert out.sender.wait_credit(10.0) == 2 * blk
        x = np.ones(blk, np.complex64)
        tick = 0
        for _ in range(3):  # two fill the window; the third finds no credit: detached
            out.send(x.copy(), tick, 0.0)
            tick += blk
        assert out.detached and out.stats.detaches == 1
        # the receiver takes its two frames (returning their credit) and the emulator goes on
        assert [rx.recv_frame(5.0)[0].time_ticks for _ in range(2)] == [0, blk]
        rx.recv_frame(0.0)  # hands the credit back
        while out.detached and tick < 200 * blk:
            out.send(x.copy(), tick, 0.0)
            tick += blk
            time.sleep(0.005)
        assert not out.detached
        missed = out.stats.dropped_samples
        assert missed >= blk  # the third block at least (more while the grant travels)
        out.send(x.copy(), tick, 0.0)
        first, second = rx.recv_frame(5.0)[0], rx.recv_frame(5.0)[0]
        assert first.flags & Flag.GAP and first.lost_samps == missed
        assert first.time_ticks == 2 * blk + missed  # the time jump is the loss, exactly
        assert not second.flags & Flag.GAP and second.lost_samps == 0  # counted once
        assert rx.stats.lost_samples == missed and out.sender._pending_lost == 0
    finally:
        rx.close(0)
        out.close()


# ---- 3: realtime with one silent transmitter ---------------------------------------------------
def test_realtime_a_silent_transmitter_is_waited_for_once_not_at_every_block(monkeypatch) -> None:
    """The slack wait restarted at every block: one silent TX held the others to a block per slack.

    The emulator's clock is a fake one that moves 21 ms per 20 ms wait (no wall clock is
    asserted): in 2 s of it, r0's 40 held blocks must all go out, with r1's silence counted.
    """
    blk, n_blocks = 1024, 40
    txs = [TxSpec("r0", _addr(), Pose(0.0, 0.0, 0.0, 0.0)), TxSpec("r1", _addr(), Pose(0.0, 0.0, 10.0, 0.0))]
    rx = RxSpec("u0", _addr(), Pose(0.0, 100.0, 0.0, 0.0))
    opts = EndpointOptions(bind=True, clock="realtime", linger_ms=0)
    senders = [StreamSender(t.addr, opts, rate_hz=1e6, spp=n_blocks * blk) for t in txs]
    cfg = EmulatorConfig(profile=load_profile("free"), txs=txs, rxs=[rx], clock="realtime", rate_hz=1e6,
                         block=blk, slack_s=0.2)
    emu = Emulator(cfg)
    try:
        r0, r1 = emu.inputs
        for s in senders:  # a bound DEALER is writable once its peer is attached (realtime drops before)
            assert s.socket.poll(10000, zmq.POLLOUT)
        senders[0].send(np.ones(n_blocks * blk, np.complex64))
        senders[1].send(np.ones(2 * blk, np.complex64))  # then silent, without EOB
        assert _wait(lambda: r0.end_tick == n_blocks * blk and r1.end_tick == 2 * blk,
                     poll=lambda: [i.poll(1 << 20) for i in emu.inputs])
        clock = [1000.0]
        monkeypatch.setattr("channel.emulator.time", types.SimpleNamespace(
            monotonic=lambda: clock[0], perf_counter=time.perf_counter, sleep=time.sleep))
        real_service = emu._service

        def service(timeout_ms: int) -> None:
            real_service(0)
            clock[0] += timeout_ms / 1000 + 0.001
            emu.stopping = emu.stopping or clock[0] > 1002.0

        emu._service = service
        emu.run()
        assert emu.tick - emu.start_tick == n_blocks * blk
        assert emu.late_samples == (n_blocks - 2) * blk
    finally:
        emu.close()
        for s in senders:
            s.close(0)


# ---- 4: samples behind the emulator's tick ------------------------------------------------------
def test_samples_behind_the_consumed_tick_are_counted_as_skipped() -> None:
    """A burst that arrives after the emulator passed its ticks vanished uncounted."""
    sender, inp = _sender_and_input()
    try:
        sender.send(np.ones(1000, np.complex64), time_ticks=0, eob=True, timeout_s=10.0)
        assert _wait(lambda: inp.end_tick == 1000, poll=lambda: inp.poll(1 << 20))
        assert np.all(inp.take(0, 2000)[:1000] == 1)  # the emulator passes tick 2000 (the burst ended)
        sender.send(np.full(1500, 2, np.complex64), time_ticks=1000, sob=True, eob=True, timeout_s=10.0)
        assert _wait(lambda: inp.end_tick == 2500, poll=lambda: inp.poll(1 << 20))
        s = inp.stats
        assert s.skipped_samples == 1000 and s.late_frames == 1
        assert s.samples + s.skipped_samples == 2500  # every sample received is accounted for
        assert np.all(inp.take(2000, 500) == 2)
    finally:
        inp.close()
        sender.close(0)


def test_samples_held_before_the_first_block_are_counted_as_skipped() -> None:
    """A realtime input heard after the emulator started: its samples before the tick vanished."""
    sender, inp = _sender_and_input()
    try:
        sender.send(np.ones(1000, np.complex64), time_ticks=0, timeout_s=10.0)
        assert _wait(lambda: inp.end_tick == 1000, poll=lambda: inp.poll(1 << 20))
        y = inp.take(600, 1000)
        assert np.all(y[:400] == 1) and np.all(y[400:] == 0)
        assert inp.stats.skipped_samples == 600
        assert inp.stats.samples == 1000  # received and kept until the emulator's first block
    finally:
        inp.close()
        sender.close(0)


def test_lockstep_starts_at_the_earliest_transmitter(tmp_path) -> None:
    """r1's first burst timed at 50000 made the emulator start there, and r0's first 50000 vanished."""
    n, later = 40000, 50000
    txs = [TxSpec(f"r{i}", _addr(), Pose(0.0, 0.0, 0.0, 0.0)) for i in range(2)]
    rx = RxSpec("u0", _addr(), Pose(0.0, 100.0, 0.0, 0.0))
    senders = [StreamSender(t.addr, EndpointOptions(bind=True), rate_hz=1e6, spp=8192) for t in txs]
    emu = Emulator(EmulatorConfig(profile=_unit_gain_profile(tmp_path), txs=txs, rxs=[rx], rate_hz=1e6, block=8192))
    receiver = StreamReceiver(rx.addr, EndpointOptions(bind=False))
    thread = _run(emu)
    feeders = [threading.Thread(target=senders[0].send, args=(np.ones(n, np.complex64),),
                                kwargs=dict(sob=True, eob=True, timeout_s=30.0)),
               threading.Thread(target=senders[1].send, args=(np.full(n, 2, np.complex64),),
                                kwargs=dict(time_ticks=later, sob=True, eob=True, timeout_s=30.0))]
    try:
        receiver.start()
        for f in feeders:
            f.start()
        frames = _collect(receiver)
        y = np.concatenate([x for _, x in frames])
        assert emu.start_tick == 0 and frames[0][0].time_ticks == 0
        assert y.size == later + n
        # r0 whole and alone (r1 silent until 50000), then r1 (a few samples off the edges: the link's delay)
        np.testing.assert_allclose(np.abs(y[8:n - 8]), 1.0, atol=1e-4)
        np.testing.assert_allclose(np.abs(y[n + 8:later - 8]), 0.0, atol=1e-4)
        np.testing.assert_allclose(np.abs(y[later + 8:-8]), 2.0, atol=1e-4)
        assert all(i.stats.skipped_samples == 0 for i in emu.inputs)
    finally:
        _shut_down(feeders, emu, thread, receiver, senders)


# ---- 5: upstream loss from the header -----------------------------------------------------------
def test_upstream_loss_is_the_headers_count_and_the_rest_of_the_jump_is_silence() -> None:
    """The whole time jump after a GAP frame was counted as lost, whatever lost_samps said."""
    addr = _addr()
    ctx = zmq.Context()
    dealer = ctx.socket(zmq.DEALER)
    dealer.linger = 0
    dealer.bind(addr)
    inp = TxInput("r0", addr, EndpointOptions(bind=False), 2e6, 1 << 20)
    try:
        assert dealer.poll(5000) and dealer.recv_multipart()  # the receiver's credit
        x = np.ones(1000, np.complex64)
        dealer.send_multipart(encode_frame(FrameHeader(num_samps=1000, seq=0, time_ticks=0, rate_hz=2e6,
                                                       flags=Flag.SOB), x))
        dealer.send_multipart(encode_frame(FrameHeader(num_samps=1000, seq=1, time_ticks=1_000_000, lost_samps=1000,
                                                       rate_hz=2e6, flags=Flag.GAP | Flag.EOB), x))
        assert _wait(lambda: inp.stats.frames == 2, poll=lambda: inp.poll(1 << 20))
        assert inp.stats.lost_samples == 1000 and inp.stats.silence_samples == 1_000_000 - 2000
    finally:
        inp.close()
        dealer.close()
        ctx.term()


# ---- 6: transmitters on other frequencies -------------------------------------------------------
def test_each_transmitter_is_shifted_by_its_offset_from_the_receivers_frequency(tmp_path) -> None:
    """Every TX was summed at baseband, whatever its centre frequency; the header had the first's."""
    n, blk, f0 = 32768, 8192, 915e6
    txs = [TxSpec(f"r{i}", _addr(), Pose(0.0, 0.0, 0.0, 0.0)) for i in range(3)]
    rx = RxSpec("u0", _addr(), Pose(0.0, 100.0, 0.0, 0.0))
    offsets_hz = (0.0, 250e3, 5e6)  # r2 lies beyond +-rate/2: not heard
    senders = [StreamSender(t.addr, EndpointOptions(bind=True), rate_hz=RATE_HZ, spp=blk, stream_id=i,
                            center_freq_hz=f0 + df) for i, (t, df) in enumerate(zip(txs, offsets_hz))]
    emu = Emulator(EmulatorConfig(profile=_unit_gain_profile(tmp_path), txs=txs, rxs=[rx], rate_hz=RATE_HZ,
                                  block=blk))
    receiver = StreamReceiver(rx.addr, EndpointOptions(bind=False))
    t = np.arange(n) / RATE_HZ
    tones = [0.5 * np.exp(2j * np.pi * 100e3 * t), 0.25 * np.exp(-2j * np.pi * 100e3 * t), 0.125 * np.ones(n)]
    feeders = [threading.Thread(target=s.send, args=(x.astype(np.complex64),),
                                kwargs=dict(sob=True, eob=True, timeout_s=30.0)) for s, x in zip(senders, tones)]
    thread = _run(emu)
    try:
        receiver.start()
        for f in feeders:
            f.start()
        frames = _collect(receiver)
        y = np.concatenate([x for _, x in frames])
        assert y.size == n and {h.center_freq_hz for h, _ in frames} == {f0}  # the receiver's (r0's) frequency
        amp = np.abs(np.fft.fft(y)) / n
        freqs = np.fft.fftfreq(n, 1 / RATE_HZ)
        strong = sorted((round(float(freqs[k])), round(float(amp[k]), 3)) for k in np.flatnonzero(amp > 0.01))
        assert strong == [(100000, 0.5), (150000, 0.25)]  # r1's -100 kHz tone 250 kHz up; r2 nowhere
        assert emu.out_of_band_samples == n and emu.stats()["out_of_band_samples"] == n
    finally:
        _shut_down(feeders, emu, thread, receiver, senders)


def test_a_receiver_frequency_is_parsed_and_refused_when_not_finite() -> None:
    """``freq=`` sets the receiver's centre frequency (the frames carry it)."""
    from channel.emulator import parse_endpoint_spec

    rx = parse_endpoint_spec("name=u1,addr=tcp://127.0.0.1:5000,freq=3.4e9", "rx")
    assert rx.center_freq_hz == 3.4e9
    assert parse_endpoint_spec("name=u1,addr=tcp://127.0.0.1:5000", "rx").center_freq_hz is None
    for bad in ("nan", "inf", "x", "1e13"):
        with pytest.raises(ConfigError, match="freq"):
            parse_endpoint_spec(f"name=u1,addr=tcp://127.0.0.1:5000,freq={bad}", "rx")


# ---- 7: an oversized pose message ---------------------------------------------------------------
def test_an_oversized_pose_is_counted_and_the_poses_behind_it_arrive() -> None:
    """libzmq dropped the connection at MAX_POSE_BYTES (ZMQ_MAXMSGSIZE): the good poses behind it went too."""
    addr = _addr()
    inp = PoseInput(addr, "pull", {"uav1": PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 0.0))})
    push = _Pusher(addr)
    try:
        push.sock.send(pose_message("uav1", Pose(0.0, 1.0, 2.0, 3.0)))
        push.sock.send(b"{" + b" " * (MAX_POSE_BYTES + 900) + b"}")
        for k in range(1, 6):
            push.sock.send(pose_message("uav1", Pose(0.1 * k, 1.0, 2.0, 3.0)))
        s = inp.stats
        _wait(lambda: s.received + s.bad >= 7, timeout_s=5.0, poll=inp.drain)
        assert (s.received, s.bad) == (6, 1) and "exceeds" in s.last_error
    finally:
        push.close()
        inp.close()


# ---- 8: --stats paths ---------------------------------------------------------------------------
@pytest.mark.parametrize("where", ["missing folder", "a directory"])
def test_a_bad_stats_path_is_refused_before_anything_starts(tmp_path, capsys, where) -> None:
    """A missing folder or a directory gave a traceback (at the first write)."""
    path = tmp_path / "no-such-folder" / "s.json" if where == "missing folder" else tmp_path
    argv = ["--tx", "name=r,addr=tcp://127.0.0.1:1", "--rx", "name=u,addr=tcp://127.0.0.1:2", "--stats", str(path)]
    with pytest.raises(ConfigError, match="--stats"):
        config_from_args(build_parser().parse_args(argv))
    assert emulator_main(argv) == 2 and "--stats" in capsys.readouterr().err


def test_a_stats_file_that_cannot_be_written_is_counted_not_fatal(tmp_path) -> None:
    """A folder removed under a running emulator: write_stats raised FileNotFoundError."""
    folder = tmp_path / "stats"
    folder.mkdir()
    cfg = EmulatorConfig(profile=load_profile("free"), txs=[TxSpec("r0", _addr(), Pose(0.0, 0.0, 0.0, 0.0))],
                         rxs=[RxSpec("u0", _addr(), Pose(0.0, 1.0, 0.0, 0.0))], stats_path=folder / "s.json")
    emu = Emulator(cfg)
    try:
        emu.write_stats()
        assert (folder / "s.json").exists()
        (folder / "s.json").unlink()
        folder.rmdir()
        emu.write_stats()
        emu.write_stats()
        assert emu.stats()["stats_write_errors"] == 2
    finally:
        emu.close()


# ---- 9, 11c: rx frames, --max-seconds ------------------------------------------------------------
@pytest.mark.parametrize("max_seconds", [float("inf"), 0.01])
def test_rx_frames_are_counted_and_max_seconds_cuts_the_last_block_with_eob(tmp_path, max_seconds) -> None:
    """rx.frames was always 0; --max-seconds rounded up to a whole block and sent no EOB."""
    rate, blk, n = 2e6, 16384, 10 * 16384
    tx, rx = TxSpec("r0", _addr(), Pose(0.0, 0.0, 0.0, 0.0)), RxSpec("u0", _addr(), Pose(0.0, 100.0, 0.0, 0.0))
    sender = StreamSender(tx.addr, EndpointOptions(bind=True), rate_hz=rate, spp=blk)
    emu = Emulator(EmulatorConfig(profile=_unit_gain_profile(tmp_path), txs=[tx], rxs=[rx], rate_hz=rate,
                                  block=blk, max_seconds=max_seconds))
    receiver = StreamReceiver(rx.addr, EndpointOptions(bind=False))
    thread = _run(emu)
    feeder = threading.Thread(target=sender.send, args=(np.ones(n, np.complex64),),
                              kwargs=dict(sob=True, eob=True, timeout_s=30.0), daemon=True)
    try:
        receiver.start()
        feeder.start()
        frames = _collect(receiver)
        thread.join(30)
        expected = n if max_seconds == float("inf") else 20000  # 0.01 s at 2 MS/s, not 2 blocks
        assert sum(h.num_samps for h, _ in frames) == expected and receiver.stats.samples == expected
        assert emu.stats()["rx"]["u0"]["frames"] == len(frames) == receiver.stats.frames
    finally:
        emu.stopping = True
        thread.join(10)
        emu.close()
        receiver.close(0)
        sender.close(0)


# ---- 10: unknown vehicles ------------------------------------------------------------------------
def test_an_unknown_vehicle_sets_last_error_and_logs_at_powers_of_two(caplog) -> None:
    """Counted, but neither logged nor in last_error."""
    addr = _addr()
    inp = PoseInput(addr, "pull", {"uav1": PoseTrackBuffer(Pose(0.0, 0.0, 0.0, 0.0))})
    push = _Pusher(addr)
    try:
        with caplog.at_level(logging.WARNING, logger="channel.emulator_poses"):
            for k in range(5):
                push.sock.send(pose_message("uav9", Pose(0.1 * k, 1.0, 2.0, 3.0)))
            _wait(lambda: inp.stats.unknown_vehicle >= 5, poll=inp.drain)
        assert inp.stats.unknown_vehicle == 5 and "uav9" in inp.stats.last_error
        lines = [r.getMessage() for r in caplog.records if "uav9" in r.getMessage()]
        assert len(lines) == 3  # the 1st, 2nd and 4th
    finally:
        push.close()
        inp.close()


# ---- 11a: SIGTERM while a receiver grants no credit ------------------------------------------------
def test_a_stop_request_does_not_wait_out_the_rx_timeout() -> None:
    """A lockstep send waited the whole --rx-timeout (here 60 s) for a receiver that took nothing."""
    blk = 4096
    tx, rx = TxSpec("r0", _addr(), Pose(0.0, 0.0, 0.0, 0.0)), RxSpec("u0", _addr(), Pose(0.0, 100.0, 0.0, 0.0))
    sender = StreamSender(tx.addr, EndpointOptions(bind=True), rate_hz=1e6, spp=blk)
    emu = Emulator(EmulatorConfig(profile=load_profile("free"), txs=[tx], rxs=[rx], rate_hz=1e6, block=blk,
                                  rx_timeout_s=60.0))
    receiver = StreamReceiver(rx.addr, EndpointOptions(bind=False), window=blk)  # one block, never taken
    thread = _run(emu)
    feeder = threading.Thread(target=sender.send, args=(np.ones(8 * blk, np.complex64),),
                              kwargs=dict(sob=True, eob=True, timeout_s=30.0), daemon=True)
    out = emu.outputs[0]
    waiting = threading.Event()

    def stop_requested() -> bool:
        waiting.set()  # looked at between two slices of the wait for credit
        return emu.stopping

    out.stop_requested = stop_requested
    try:
        receiver.start()
        feeder.start()
        assert _wait(lambda: out.stats.samples == blk, timeout_s=30.0)  # the first block took the credit
        assert waiting.wait(10.0), "the second block's wait for credit never looks at a stop request"
        emu.stopping = True
        thread.join(10)
        stuck = thread.is_alive()
        assert not stuck, "the emulator is still waiting for credit"
        st = emu.stats()["rx"]["u0"]
        assert st["dropped_samples"] == blk and st["detaches"] == 0
    finally:
        emu.stopping = True
        thread.join(1)
        if not thread.is_alive():  # never close sockets under a thread still using them
            emu.close()
        receiver.close(0)
        sender.close(0)


# ---- 11b: receivers on one vehicle ---------------------------------------------------------------
def test_receivers_on_one_vehicle_with_different_initial_poses_are_refused() -> None:
    """The second receiver silently got the first one's initial pose."""
    txs = [TxSpec("r0", "tcp://127.0.0.1:1", Pose(0.0, 0.0, 0.0, 0.0))]
    rxs = [RxSpec("u0", "tcp://127.0.0.1:2", Pose(0.0, 100.0, 0.0, 40.0), "uav1"),
           RxSpec("u1", "tcp://127.0.0.1:3", Pose(0.0, 500.0, 0.0, 10.0), "uav1")]
    with pytest.raises(ConfigError, match="initial pose"):
        EmulatorConfig(profile=load_profile("free"), txs=txs, rxs=rxs)
    same = [rxs[0], RxSpec("u1", "tcp://127.0.0.1:3", rxs[0].pose, "uav1")]
    EmulatorConfig(profile=load_profile("free"), txs=txs, rxs=same)  # the same pose twice is fine
