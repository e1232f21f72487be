"""Review 9 of the vusrp RX path: tuning band limit, ``num_more``, realtime fresh starts, large
resampling factors, ``spp=`` in stream args.

The frames come from in-memory sources (exact control over ticks, rates, centre frequencies,
flags and, for the realtime start, arrival times on a fake clock), so every test is fast and
needs no wall-clock timing.
"""

from __future__ import annotations

import numpy as np
import pytest

from vusrp import ConfigError, RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode
from vusrp.endpoint import EndpointOptions, StreamReceiver
from vusrp.frontend import RxFrontEnd
from vusrp.resample import StreamingResampler, rate_ratio
from vusrp.rx import RXStreamer
from vusrp.wire import Flag, Format, FrameHeader, Kind

from tests.frame_sources import ListSource

__all__: list[str] = []

TIMEOUT_S = 0.02  # the in-memory sources answer at once; a timeout means they are empty


def _frame(seq: int, tick: int, rate_hz: float, x: np.ndarray, flags: int = 0, lost: int = 0,
           freq_hz: float = 0.0) -> tuple[FrameHeader, np.ndarray]:
    header = FrameHeader(Kind.DATA, Format.FC32, Flag(flags), 0, x.size, seq, tick, lost, rate_hz, freq_hz)
    return header, np.asarray(x, np.complex64)


def _frames(x: np.ndarray, rate_hz: float, sizes: list[int], freq_hz: float = 0.0) -> list:
    """*x* cut into frames of *sizes* (cycled), contiguous from tick 0, SOB first, EOB last."""
    out, pos, k = [], 0, 0
    while pos < x.size:
        n = min(sizes[k % len(sizes)], x.size - pos)
        flags = (Flag.SOB if pos == 0 else 0) | (Flag.EOB if pos + n == x.size else 0)
        out.append(_frame(k, pos, rate_hz, x[pos:pos + n], flags, freq_hz=freq_hz))
        pos, k = pos + n, k + 1
    return out


def _streamer(frames, rx_rate_hz: float, source=None, start: bool = True, **kwargs) -> RXStreamer:
    """A streamer (no noise: exact comparisons) on *frames*, started at once unless *start* is False."""
    frontend = RxFrontEnd(np.random.default_rng(1), rate_hz=rx_rate_hz, noise_dbfs=None)
    streamer = RXStreamer(source if source is not None else ListSource(frames), StreamArgs("fc32"), frontend,
                          **kwargs)
    if start:
        streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    return streamer


def _receive_all(streamer: RXStreamer, size: int = 1 << 16) -> tuple[np.ndarray, int]:
    """Every sample until the source runs dry; and the RX tick of the first one."""
    buf, md, got, first = np.zeros(size, np.complex64), RXMetadata(), [], None
    for _ in range(10_000):
        n = streamer.recv(buf, md, TIMEOUT_S)
        if n:
            if first is None:
                first = md.time_spec.to_ticks(streamer.frontend.rate_hz)
            got.append(buf[:n].copy())
        elif md.error_code == RXMetadataErrorCode.timeout:
            return np.concatenate(got) if got else np.zeros(0, np.complex64), first
    raise AssertionError("the stream never ran dry")


def _tone(rate_hz: float, freq_hz: float, n: int, amplitude: float = 0.5) -> np.ndarray:
    return (amplitude * np.exp(2j * np.pi * freq_hz * np.arange(n) / rate_hz)).astype(np.complex64)


def _peak(y: np.ndarray, rate_hz: float) -> tuple[float, float]:
    """(level in dBFS, frequency in Hz) of the strongest bin, away from the burst edges."""
    y = y[2000:-2000]
    spectrum = np.abs(np.fft.fft(y)) / y.size
    i = int(np.argmax(spectrum))
    return 20 * np.log10(spectrum[i] + 1e-30), float(np.fft.fftfreq(y.size, 1 / rate_hz)[i])


# --- 1. the tuning offset: mixed at the source rate, cut to the RX band -------------------------

@pytest.mark.parametrize("tx_rate_hz,rx_rate_hz,tone_hz,offset_hz,heard", [
    (2e6, 2e6, 800e3, 500e3, None),      # physically +1.3 MHz: outside +-1 MHz (it aliased to -700 kHz)
    (2e6, 2e6, 200e3, 500e3, 700e3),     # physically +700 kHz: inside
    (4e6, 2e6, 0.9e6, 0.5e6, None),      # physically +1.4 MHz: outside (it aliased to -600 kHz)
    (4e6, 2e6, 1.5e6, -0.9e6, 600e3),    # physically +600 kHz: inside (it was removed, -71 dBFS)
    (4e6, 2e6, 1.5e6, -1.5e6, 0.0),      # physically at 0 Hz
    (1e6, 2e6, 300e3, 500e3, 800e3),     # upsampled: +800 kHz, inside the wider RX band
    (1e6, 2e6, -300e3, 800e3, 500e3),    # the RX band holds what the TX band's own edge does not
])
def test_beyond_the_rx_band_nothing_gets_through_and_inside_it_does(tx_rate_hz, rx_rate_hz, tone_hz, offset_hz,
                                                                   heard):
    x = _tone(tx_rate_hz, tone_hz, 40_000)
    streamer = _streamer(_frames(x, tx_rate_hz, [4096], freq_hz=offset_hz), rx_rate_hz)
    y, first = _receive_all(streamer)
    assert first == 0 and y.size == round(x.size * rx_rate_hz / tx_rate_hz)  # exact timing, tail flushed
    level_db, at_hz = _peak(y, rx_rate_hz)
    if heard is None:
        assert level_db < -45.0, (level_db, at_hz)
    else:
        assert level_db == pytest.approx(-6.02, abs=0.1)
        assert at_hz == pytest.approx(heard, abs=rx_rate_hz / (y.size - 4000) * 1.5)


@pytest.mark.parametrize("tx_rate_hz,rx_rate_hz,offset_hz", [
    (2e6, 2e6, 437_500.0),   # band limit alone
    (4e6, 2e6, -1.3e6),      # band limit in the decimating filter
    (1e6, 2e6, 300e3),       # band limit in the interpolating filter
    (4e6, 2e6, 250e3),       # the resampler's own low-pass does it
])
def test_tuned_output_does_not_depend_on_the_framing(tx_rate_hz, rx_rate_hz, offset_hz):
    rng = np.random.default_rng(91)
    x = (0.2 * (rng.standard_normal(30_000) + 1j * rng.standard_normal(30_000))).astype(np.complex64)
    whole, first_whole = _receive_all(_streamer(_frames(x, tx_rate_hz, [x.size], offset_hz), rx_rate_hz))
    sizes = [int(s) for s in rng.integers(1, 3000, 40)]
    parts, first_parts = _receive_all(_streamer(_frames(x, tx_rate_hz, sizes, offset_hz), rx_rate_hz))
    assert first_whole == first_parts == 0
    np.testing.assert_array_equal(parts, whole)


def test_the_band_limit_keeps_timestamps_exact():
    """An impulse at tick 5000 through a 300 kHz offset at equal rates comes out at tick 5000."""
    x = np.zeros(10_000, np.complex64)
    x[5000] = 0.5
    y, first = _receive_all(_streamer(_frames(x, 1e6, [1000], freq_hz=300e3), 1e6))
    assert first == 0 and y.size == x.size
    assert int(np.argmax(np.abs(y))) == 5000


def test_no_offset_at_equal_rates_is_passed_through_untouched():
    rng = np.random.default_rng(92)
    x = (0.1 * (rng.standard_normal(5000) + 1j * rng.standard_normal(5000))).astype(np.complex64)  # < full scale
    y, _ = _receive_all(_streamer(_frames(x, 1e6, [700]), 1e6))
    np.testing.assert_array_equal(y, x)


# --- 2. num_more: no end of burst; the next command continues contiguously ---------------------

def _ramp_stream(n: int = 5000, frame: int = 500) -> RXStreamer:
    """A stopped streamer over a ramp (sample i is i * 1e-4) at 1 MS/s."""
    x = (np.arange(n) * 1e-4).astype(np.complex64)
    return _streamer(_frames(x, 1e6, [frame]), 1e6, start=False)


def _index(buf: np.ndarray) -> int:
    return round(float(buf[0].real) * 1e4)


def test_num_more_has_no_end_of_burst_and_the_next_command_continues_contiguously():
    streamer = _ramp_stream()
    buf, md = np.zeros(5000, np.complex64), RXMetadata()
    streamer.issue_stream_cmd(StreamCMD(StreamMode.num_more, num_samps=1000))
    assert streamer.recv(buf, md, TIMEOUT_S) == 1000 and not md.end_of_burst
    streamer.issue_stream_cmd(StreamCMD(StreamMode.num_more, num_samps=1000))
    assert streamer.recv(buf, md, TIMEOUT_S) == 1000 and not md.end_of_burst
    assert md.time_spec.to_ticks(1e6) == 1000 and _index(buf) == 1000  # nothing dropped between
    streamer.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=300))
    assert streamer.recv(buf, md, TIMEOUT_S) == 300 and md.end_of_burst
    assert md.time_spec.to_ticks(1e6) == 2000 and _index(buf) == 2000


def test_num_more_then_num_done_issued_back_to_back_add_up():
    streamer = _ramp_stream()
    streamer.issue_stream_cmd(StreamCMD(StreamMode.num_more, num_samps=1000))
    streamer.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=1000))
    buf, md, total = np.zeros(700, np.complex64), RXMetadata(), 0
    while not md.end_of_burst:
        n = streamer.recv(buf, md, TIMEOUT_S)
        assert n and md.time_spec.to_ticks(1e6) == total == _index(buf)
        total += n
    assert total == 2000


def test_num_more_with_no_command_after_it_is_a_broken_chain():
    streamer = _ramp_stream()
    buf, md = np.zeros(5000, np.complex64), RXMetadata()
    streamer.issue_stream_cmd(StreamCMD(StreamMode.num_more, num_samps=800))
    assert streamer.recv(buf, md, TIMEOUT_S) == 800 and not md.end_of_burst
    assert streamer.recv(buf, md, TIMEOUT_S) == 0 and md.error_code == RXMetadataErrorCode.broken_chain
    assert streamer.recv(buf, md, TIMEOUT_S) == 0 and md.error_code == RXMetadataErrorCode.timeout  # stopped


def test_a_command_issued_while_num_done_runs_is_queued_behind_it():
    streamer = _ramp_stream()
    buf, md = np.zeros(5000, np.complex64), RXMetadata()
    streamer.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=1000))
    streamer.issue_stream_cmd(StreamCMD(StreamMode.num_done, num_samps=400))
    assert streamer.recv(buf, md, TIMEOUT_S) == 1000 and md.end_of_burst and _index(buf) == 0
    assert streamer.recv(buf, md, TIMEOUT_S) == 400 and md.end_of_burst and _index(buf) == 1000
    assert streamer.recv(buf, md, TIMEOUT_S) == 0 and md.error_code == RXMetadataErrorCode.timeout


# --- 3. a fresh realtime start drops what was queued before it ---------------------------------

class _FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def now(self) -> float:
        return self.t


class _RealtimeQueue(StreamReceiver):
    """A realtime receiver stand-in: each frame arrives *delay* seconds (fake clock) after it is asked for."""

    def __init__(self, frames: list[tuple[float, tuple[FrameHeader, np.ndarray]]], clock: _FakeClock,
                 clock_mode: str = "realtime") -> None:  # no socket: nothing of the base class runs
        self.options = EndpointOptions(bind=False, clock=clock_mode)
        self.frames = list(frames)
        self.clock = clock

    def start(self) -> None:
        """Nothing to grant."""

    def discard(self) -> int:
        """ZeroMQ's own queue is empty; the backlog is still in flight (the kernel's buffers)."""
        return 0

    def close(self, linger_ms: int | None = None) -> None:
        """Nothing to release."""

    def recv_frame(self, timeout_s: float | None = None):
        if not self.frames:
            self.clock.t += timeout_s or 0.0
            return None
        delay, frame = self.frames.pop(0)
        self.clock.t += delay
        return frame


def _backlog_then_live(rate_hz: float = 1e6, n: int = 10_000):
    """50 frames stamped 0.08-0.58 s arriving at once (queued before the start), then the live
    stream from 1.01 s, its first frame carrying the 430,000 samples the sender dropped."""
    x = np.ones(n, np.complex64)
    frames = [(0.0, _frame(k, 80_000 + k * n, rate_hz, x)) for k in range(50)]
    frames.append((0.008, _frame(50, 1_010_000, rate_hz, x, Flag.GAP, lost=430_000)))
    frames += [(0.01, _frame(51 + k, 1_020_000 + k * n, rate_hz, x)) for k in range(3)]
    return frames


def test_a_fresh_realtime_start_drops_the_backlog_and_the_loss_before_it():
    clock = _FakeClock()
    streamer = _streamer(None, 1e6, source=_RealtimeQueue(_backlog_then_live(), clock), start=False)
    streamer._monotonic = clock.now
    streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    buf, md = np.zeros(10_000, np.complex64), RXMetadata()
    n = streamer.recv(buf, md, TIMEOUT_S)
    # the live frame arrived 8 ms after the command: at most 8 ms of its loss is after the start
    assert n == 0 and md.error_code == RXMetadataErrorCode.overflow and md.lost_samples == 8000
    assert md.time_spec.to_ticks(1e6) == 1_010_000
    assert streamer.recv(buf, md, TIMEOUT_S) == 10_000 and md.time_spec.to_ticks(1e6) == 1_010_000
    assert streamer.overflows == 1 and streamer.lost_samples == 8000


def test_a_realtime_stream_stamped_from_zero_after_the_start_loses_nothing():
    """A realtime TX stamps its own count from 0 (not the RX's clock): nothing sent after the command is dropped."""
    clock = _FakeClock()
    x = np.ones(1000, np.complex64)
    frames = [(0.005, _frame(0, 0, 1e6, x, Flag.SOB))] + [(0.0, _frame(k, k * 1000, 1e6, x)) for k in range(1, 8)]
    streamer = _streamer(None, 1e6, source=_RealtimeQueue(frames, clock), start=False)
    streamer._monotonic = clock.now
    streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    y, first = _receive_all(streamer)
    assert first == 0 and y.size == 8000 and streamer.overflows == 0


def test_lockstep_keeps_what_was_queued_before_the_start():
    clock = _FakeClock()
    streamer = _streamer(None, 1e6, source=_RealtimeQueue(_backlog_then_live(), clock, "lockstep"), start=False)
    streamer._monotonic = clock.now
    streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    buf, md = np.zeros(10_000, np.complex64), RXMetadata()
    assert streamer.recv(buf, md, TIMEOUT_S) == 10_000 and md.time_spec.to_ticks(1e6) == 80_000


# --- 4. resampling factors beyond 1000 -----------------------------------------------------------

def test_61_44_ms_s_and_1_ms_s_resample_with_the_exact_ratio():
    assert rate_ratio(1e6, 61.44e6) == (1536, 25)
    assert rate_ratio(61.44e6, 1e6) == (25, 1536)
    filt = StreamingResampler(1536, 25)
    assert filt.taps.size == 30_721 and filt._poly.shape == (1536, 21)
    with pytest.raises(ConfigError, match="cannot resample 1 -> 1e\\+09 Hz"):
        rate_ratio(1.0, 1e9)


@pytest.mark.parametrize("tx_rate_hz,rx_rate_hz", [(1e6, 61.44e6), (61.44e6, 1e6)])
def test_a_1536_factor_is_resampled_in_recv_and_framing_does_not_matter(tx_rate_hz, rx_rate_hz):
    n = 3000 if tx_rate_hz < rx_rate_hz else 3 * 61_440
    x = _tone(tx_rate_hz, 0.01 * min(tx_rate_hz, rx_rate_hz), n)
    whole, first = _receive_all(_streamer(_frames(x, tx_rate_hz, [n]), rx_rate_hz))
    parts, _ = _receive_all(_streamer(_frames(x, tx_rate_hz, [1000, 777, 2048]), rx_rate_hz))
    assert first == 0 and whole.size == round(n * rx_rate_hz / tx_rate_hz)
    np.testing.assert_array_equal(parts, whole)
    middle = whole[whole.size // 4: -whole.size // 4]
    np.testing.assert_allclose(np.abs(middle), 0.5, atol=0.01)


# --- 5. spp= in the stream args -----------------------------------------------------------------

@pytest.mark.parametrize("args,match", [("spp=abc", "spp='abc' is not an integer"), ("spp=-5", "spp='-5' must be"),
                                        ("spp=0", "spp='0' must be"), ("spp=1,spp=2", "spp= given twice")])
def test_a_bad_spp_is_a_config_error_naming_the_key(args, match):
    frontend = RxFrontEnd(np.random.default_rng(1), noise_dbfs=None)
    with pytest.raises(ConfigError, match=f"stream args: {match}"):
        RXStreamer(ListSource([]), StreamArgs("fc32", args=args), frontend)


def test_a_good_spp_is_the_max_num_samps():
    frontend = RxFrontEnd(np.random.default_rng(1), noise_dbfs=None)
    assert RXStreamer(ListSource([]), StreamArgs("fc32", args="spp=500"), frontend).get_max_num_samps() == 500
    assert RXStreamer(ListSource([]), StreamArgs("fc32"), frontend).get_max_num_samps() == 2040
