"""``RXStreamer``: UHD's ``rx_streamer`` over any frame source (vusrp, GNU Radio, SigMF).

A *frame source* has ``start()``, ``recv_frame(timeout_s) -> (FrameHeader, samples) | None``,
``discard()`` and ``close()``. The streamer turns frames into UHD ``recv`` semantics:

* ``recv`` fills the whole buffer unless a timeout, an end of burst, an overflow or the end
  of a ``num_done`` command comes first; ``RXMetadata.time_spec`` is the first sample's time.
* An overflow (frames lost upstream: ``GAP`` or a sequence jump) returns 0 samples with
  ``error_code == overflow`` and ``lost_samples`` exact; the next ``recv`` carries the time
  of the next good sample, as UHD does.
* ``out_of_sequence`` is set with the overflow when the loss shows as a sequence jump.
* A timed stream command (``stream_now=False``) whose time has already passed when its first
  frame arrives returns ``error_code == late`` and does not start the stream (UHD's
  ``ERROR_CODE_LATE_COMMAND``).
* Malformed frames dropped by the transport are reported once as ``bad_packet`` (0 samples)
  on the next ``recv``; the stream goes on.
* A forward time jump that is not a loss (the transmitter was silent) is received as what
  a radio hears then: the noise floor. It is made as it is read, ``_SILENCE_CHUNK`` samples
  at a time from its own generator (seeded by one draw of the front end's when the jump is
  seen), so a jump of 2**26 samples costs no more memory than a short one, and the frames
  after it draw the same noise however the silence is read.
* Stream commands follow UHD's ``stream_cmd_t``: ``num_done`` ends with ``end_of_burst``;
  ``num_more`` does not, and expects another command: a ``num_more``/``num_done`` issued before
  or after its end continues contiguously (the counts add up), while a ``recv`` that finds it
  ended with no command behind it returns ``broken_chain`` (0 samples) and the stream stops.
  A command issued while a ``num_done`` runs is queued behind it (its ``time_spec`` is not
  used); ``start_cont`` replaces what runs, ``stop_cont`` clears everything.
* A stream stopped and started again on a ``type=file`` source without pacing (lockstep)
  continues with the samples not yet delivered: a file has no backlog, and what is left of
  the frame last read is the next samples of the file (a timed start drops those before it).
* A fresh ``stream_now`` start on a realtime ``type=zmq`` source drops the frames that were
  queued before it (in ZeroMQ's queue, or still in the kernel's socket buffers). A realtime
  sender sends no frame before its first sample's time, so a frame stamped ``s`` that arrived
  ``d`` after the command proves that whatever was sent after the command is stamped at or
  after ``s - d``. At the command the streamer reads what is already there (at most
  ``_DRAIN_S``, up to the first frame it has to wait for) and drops every frame that ends
  before the largest such bound; a loss reported before it is not counted either. The bound
  is in the sender's own time (a realtime TX stamps its own count from 0, not the RX device's
  clock, so the device clock cannot serve), and no frame sent after the command is dropped.
* Frames at another rate are resampled; frames at another centre frequency are mixed to the
  offset at their own rate first and cut to the RX band (see ``frontend.RxTuning``; the band
  limit runs in the same filter as the resampling). Filtered samples sit on the RX tick grid
  at the time of the input they come from: a loss, a time jump, or a new rate or offset in the
  input restarts the filter (no filter history across it), an end of burst flushes it, and
  losses are counted in RX samples.
* ``set_rx_rate`` while streaming restarts the stream's timing, as on a real radio: samples
  already received at the old rate are still delivered (with their times; one ``recv`` never
  mixes rates), what follows comes at the new rate with its true ``time_spec``, and no loss
  or silence is inferred across the change. A pending timed start keeps its time in seconds.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .args import parse_args
from .endpoint import StreamReceiver
from .errors import ConfigError
from .frontend import RxFrontEnd, RxTuning, fc32_from_sc16
from .resample import StreamingResampler, rate_ratio
from .types import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, rescale_ticks
from .wire import Flag, Format, FrameHeader

__all__ = ["RXStreamer"]

log = logging.getLogger(__name__)
_SILENCE_CHUNK = 1 << 16
_MAX_SILENCE = 1 << 26  # larger forward jumps are a new timeline, not silence
_MAX_SPP = 1 << 24
# a fresh realtime start reads what is queued: for at most this long, this many frames, until
# a frame that had to be waited for this long (it was sent after the command)
_DRAIN_S = 0.02
_DRAIN_FRAMES = 256
_WAITED_S = 1e-3


def _paced(source) -> bool:
    """A realtime ``type=zmq`` receiver: its sender paces frames by their time stamps."""
    return isinstance(source, StreamReceiver) and source.options.clock == "realtime"


def _parse_spp(args: str | None) -> int:
    """``spp=N`` from a ``StreamArgs.args`` string (0: not given); ConfigError naming the key."""
    try:
        return parse_args(args or "").int("spp", 0, minimum=1, maximum=_MAX_SPP)
    except ConfigError as exc:
        raise ConfigError(str(exc).replace("device args:", "stream args:", 1)) from None


@dataclass
class _Chunk:
    first_tick: int
    samples: np.ndarray  # complex64 after the front end, in the cpu format
    rate_hz: float  # the RX rate it was received at (its ticks count at this rate)
    sob: bool = False
    eob: bool = False
    # (lost, out of sequence): report an overflow before delivering this chunk
    overflow: tuple[int, bool] | None = None
    # a silence not made yet: `silence` samples of noise floor from `noise_rng` (samples is empty)
    silence: int = 0
    noise_rng: np.random.Generator | None = None


class RXStreamer:
    """Receive samples from a frame source with UHD's ``recv`` semantics.

    Parameters
    ----------
    source
        The frame source.
    stream_args : StreamArgs
        ``cpu_format`` ``fc32`` (complex64 buffers) or ``sc16`` (int16 (n, 2) buffers);
        ``args`` may hold ``spp=N``.
    frontend : RxFrontEnd
        The receive chain (its rate and frequency are the device's current settings).
    on_time : callable
        Told the time (a :class:`TimeSpec`) of the next sample after each ``recv`` (the lockstep clock).
    realtime : bool, optional
        Drop the frames queued before a fresh start (see the module docstring); default: when
        *source* is a realtime ``StreamReceiver``.

    Raises
    ------
    ConfigError
        A malformed ``spp=`` (not an integer, or below 1).
    """

    # the wall clock of the fresh-start drain (a test replaces it)
    _monotonic = staticmethod(time.monotonic)

    def __init__(self, source, stream_args: StreamArgs, frontend: RxFrontEnd,
                 on_time: Callable[[TimeSpec], None] | None = None, realtime: bool | None = None) -> None:
        self.source = source
        self.stream_args = stream_args
        self.cpu_format = stream_args.cpu_format
        self.frontend = frontend
        self._on_time = on_time
        self._streaming = False
        self._remaining: int | None = None  # num_done / num_more countdown
        self._more = False  # the countdown ends in a num_more: no end of burst, another command expected
        self._queued: list[tuple[int, bool]] = []  # (count, more) of commands behind a num_done
        self._realtime = _paced(source) if realtime is None else bool(realtime)
        self._replay: list[tuple[FrameHeader, np.ndarray]] = []  # frames read by a fresh start's drain
        self._start_tick: int | None = None
        self._start_time: TimeSpec | None = None  # the commanded start (``_start_tick`` at ``_rate``)
        self._chunks: list[_Chunk] = []
        self._rate = frontend.rate_hz  # the RX rate that _expected, _start_tick and the resampler use
        self._expected: int | None = None  # next tick (at the RX rate)
        self._last_seq: int | None = None
        self._pending_loss: tuple[int, bool] | None = None  # a loss seen before its first output sample
        self._bad_seen = 0
        self._resampler: StreamingResampler | None = None
        self._resample_key: tuple[float, float] | None = None
        self._resample_next_in = 0  # source tick that continues the resampler's input
        self._resample_fed = 0  # inputs fed (padding included)
        self._resample_made = 0  # outputs made (skipped ones included)
        self._resample_skip = 0  # outputs still to drop (they precede the first input)
        self._resample_tick = 0  # RX tick of the next output kept
        self._tuning: RxTuning | None = None  # the last plan (source rate, RX rate, offset): one per change
        self._late: TimeSpec | None = None  # a late timed start found at the command, reported by recv
        self.overflows = 0
        self.lost_samples = 0
        self.spp = _parse_spp(stream_args.args) or 2040

    # UHD API -----------------------------------------------------------------------
    def get_max_num_samps(self) -> int:
        """Samples per packet (UHD's ``get_max_num_samps``)."""
        return self.spp

    def get_num_channels(self) -> int:
        """Always 1."""
        return 1

    def issue_stream_cmd(self, cmd: StreamCMD) -> None:
        """Start, stop, or take a fixed number of samples (UHD's stream modes; see the module docstring)."""
        mode = StreamMode(cmd.stream_mode)
        self._late = None  # a later command replaces a late one not yet reported
        if mode == StreamMode.stop_cont:
            self._streaming = False
            self._remaining = None
            self._more = False
            self._queued.clear()
            return
        count = None if mode == StreamMode.start_cont else int(cmd.num_samps)
        more = mode == StreamMode.num_more
        if self._streaming and count is not None and self._remaining is not None:
            if self._more:
                # the chain goes on: contiguous with the num_more before it (running or ended)
                self._remaining += count
                self._more = more
            else:
                self._queued.append((count, more))  # after the num_done that runs
            return
        fresh = not self._streaming
        resume = fresh and getattr(self.source, "resumable", False)
        if resume:
            # A file without pacing has no backlog: what it has not delivered (the rest of a
            # frame, the filter's history) is the next samples, not stale ones.
            self._sync_rate()
        elif fresh:
            # A fresh start: what queued while stopped is not an overflow, nor is the filter's
            # history part of the new stream.
            self._chunks.clear()
            self.source.discard()
            self._expected = None
            self._last_seq = None
            self._pending_loss = None
            self._resampler = None
            self._resample_key = None
            self._replay.clear()
            self._rate = self.frontend.rate_hz
        self._streaming = True
        self.source.start()
        self._remaining = count
        self._more = more
        self._queued.clear()
        self._start_time = None if cmd.stream_now else cmd.time_spec
        self._start_tick = None if cmd.stream_now else cmd.time_spec.to_ticks(self._rate)
        if resume and self._start_time is not None:
            self._start_in_kept()
        if fresh and cmd.stream_now and self._realtime:
            self._drop_backlog()

    def recv(self, buffer: np.ndarray, metadata: RXMetadata, timeout: float = 0.1) -> int:
        """Fill *buffer* with samples; return how many (UHD's ``recv``)."""
        metadata.reset()
        if self._chunks and self._chunks[0].overflow is not None:
            self._report_overflow(metadata, self._chunks[0])
            return 0
        if self._new_bad_frames():
            metadata.error_code = RXMetadataErrorCode.bad_packet
            return 0
        if self._late is not None:
            # a timed start on a resumed file whose next sample is already past the time
            metadata.error_code = RXMetadataErrorCode.late
            metadata.has_time_spec = True
            metadata.time_spec, self._late = self._late, None
            return 0
        if not self._streaming:
            time.sleep(max(0.0, timeout))  # UHD waits the whole timeout
            metadata.error_code = RXMetadataErrorCode.timeout
            return 0
        if self._remaining == 0 and self._more:
            # a num_more ran out and no command followed it: UHD's broken chain; the stream stops
            self._streaming = False
            self._remaining = None
            self._more = False
            metadata.error_code = RXMetadataErrorCode.broken_chain
            return 0
        out = buffer.reshape(-1) if self.cpu_format == "fc32" else buffer.reshape(-1, 2)
        want = out.shape[0] if self._remaining is None else min(out.shape[0], self._remaining)
        deadline = time.monotonic() + timeout
        filled = 0
        rate = self._rate
        while filled < want:
            if not self._chunks:
                if not self._pull(deadline, metadata):
                    break
                continue
            chunk = self._chunks[0]
            if chunk.silence:
                chunk = self._make_silence()
            if chunk.overflow is not None:
                if filled == 0:
                    self._report_overflow(metadata, chunk)
                break  # the samples before the loss go out first; the overflow on the next recv
            if filled and chunk.rate_hz != rate:
                break  # a buffer holds one rate (samples received before a set_rx_rate go alone)
            take = min(want - filled, chunk.samples.shape[0])
            if filled == 0:
                rate = chunk.rate_hz
                metadata.has_time_spec = True
                metadata.time_spec = TimeSpec.from_ticks(chunk.first_tick, rate)
                metadata.start_of_burst = chunk.sob
            out[filled:filled + take] = chunk.samples[:take]
            filled += take
            if take == chunk.samples.shape[0]:
                self._chunks.pop(0)
                if chunk.eob:
                    metadata.end_of_burst = True
                    break
            else:
                chunk.samples = chunk.samples[take:]
                chunk.first_tick += take
                chunk.sob = False
        if filled == 0 and metadata.error_code == RXMetadataErrorCode.none and not metadata.end_of_burst:
            bad = self._new_bad_frames()
            metadata.error_code = RXMetadataErrorCode.bad_packet if bad else RXMetadataErrorCode.timeout
        if self._remaining is not None and filled:
            self._remaining -= filled
            if self._remaining == 0 and not self._more:  # a num_more ends without one, waiting for more
                metadata.end_of_burst = True
                if self._queued:
                    self._remaining, self._more = self._queued.pop(0)
                else:
                    self._streaming = False
                    self._remaining = None
        if filled and self._on_time is not None:
            self._on_time(TimeSpec.from_ticks(metadata.time_spec.to_ticks(rate) + filled, rate))
        return filled

    # internals ---------------------------------------------------------------------
    def _new_bad_frames(self) -> bool:
        """True (once) when the source dropped malformed frames since the last report."""
        bad = getattr(getattr(self.source, "stats", None), "bad_frames", 0)
        if bad > self._bad_seen:
            self._bad_seen = bad
            return True
        return False

    def _start_in_kept(self) -> None:
        """A timed start on a resumed file: drop the samples kept from before it.

        When the first one kept is already past the time, the command is late (UHD's
        ``ERROR_CODE_LATE_COMMAND`` on the next ``recv``) and the stream does not start.
        """
        while self._chunks:
            chunk = self._chunks[0]
            start = self._start_time.to_ticks(chunk.rate_hz)  # a chunk counts ticks at its own rate
            count = chunk.silence or chunk.samples.shape[0]
            if chunk.first_tick > start:
                self._late = TimeSpec.from_ticks(chunk.first_tick, chunk.rate_hz)
                self._streaming = False
                self._remaining = None
                self._start_tick = self._start_time = None
                return
            if chunk.first_tick + count <= start:
                self._chunks.pop(0)  # before the start: not part of this stream
                continue
            skip = start - chunk.first_tick
            if chunk.silence:
                chunk.silence -= skip
            else:
                chunk.samples = chunk.samples[skip:]
            chunk.first_tick = start
            chunk.sob = False
            chunk.overflow = None  # a loss before the commanded start is not part of this stream
            self._start_tick = self._start_time = None
            return

    def _report_overflow(self, metadata: RXMetadata, chunk: _Chunk) -> None:
        """Report, once, the loss just before *chunk* (whose first sample is the next good one)."""
        lost, out_of_sequence = chunk.overflow
        chunk.overflow = None
        metadata.error_code = RXMetadataErrorCode.overflow
        metadata.lost_samples = lost
        metadata.out_of_sequence = out_of_sequence
        metadata.has_time_spec = True
        metadata.time_spec = TimeSpec.from_ticks(chunk.first_tick, chunk.rate_hz)

    def _queue(self, chunk: _Chunk) -> None:
        """Append *chunk*; a loss not yet reported is reported just before it."""
        if self._pending_loss is not None:
            chunk.overflow = self._pending_loss
            self.overflows += 1
            self.lost_samples += self._pending_loss[0]
            self._pending_loss = None
        self._chunks.append(chunk)

    def _append_silence(self, first_tick: int, count: int) -> None:
        """What the radio hears while the transmitter is silent: the noise floor, made when read."""
        seed = int(self.frontend.rng.integers(0, 1 << 63))
        empty = np.zeros((0,) if self.cpu_format == "fc32" else (0, 2), np.complex64 if self.cpu_format == "fc32"
                         else np.int16)
        self._queue(_Chunk(first_tick, empty, self._rate, silence=count,
                           noise_rng=np.random.Generator(np.random.PCG64(seed))))

    def _make_silence(self) -> _Chunk:
        """Make the next ``_SILENCE_CHUNK`` samples (at most) of the silence at the queue's head."""
        pending = self._chunks[0]
        n = min(_SILENCE_CHUNK, pending.silence)
        y = self.frontend.process(np.zeros(n, np.complex64), pending.first_tick, self.frontend.center_freq_hz,
                                  rng=pending.noise_rng)
        made = _Chunk(pending.first_tick, self.frontend.to_cpu(y, self.cpu_format), pending.rate_hz,
                      overflow=pending.overflow)
        pending.overflow = None
        pending.first_tick += n
        pending.silence -= n
        if pending.silence:
            self._chunks.insert(0, made)
        else:
            self._chunks[0] = made
        return made

    def _sync_rate(self) -> None:
        """Follow a ``set_rx_rate``: the stream's timing restarts at the new rate.

        The filter's tail is delivered at the old rate; ``_expected`` is dropped, so nothing
        (no silence, no loss) is inferred from comparing ticks of the two rates; a pending
        timed start is converted from its time in seconds.
        """
        rate = self.frontend.rate_hz
        if rate == self._rate:
            return
        if self._resampler is not None:
            self.frontend.rate_hz = self._rate  # the tail was received at the old rate
            try:
                self._close_resampler()
            finally:
                self.frontend.rate_hz = rate
        self._rate = rate
        self._expected = None
        if self._start_tick is not None and self._start_time is not None:
            self._start_tick = self._start_time.to_ticks(rate)

    def _open_resampler(self, header: FrameHeader, tuning: RxTuning) -> None:
        """A fresh filter (zero history) whose input starts at the frame's first sample."""
        rate = self._rate
        up, down = rate_ratio(header.rate_hz, rate)
        if abs(up / down - rate / header.rate_hz) > 1e-9 * rate / header.rate_hz:
            log.warning("resampling %g -> %g Hz approximated as %d/%d", header.rate_hz, rate, up, down)
        resampler = StreamingResampler(up, down, tuning.taps(up, down))
        up, down = resampler.up, resampler.down
        origin = header.time_ticks
        # Start the input `pad` zeros early so that every output lands on an RX tick; the
        # zeros are what the fresh filter's history holds anyway, so no output value changes.
        pad = origin % down
        self._resampler, self._resample_key = resampler, (header.rate_hz, rate, tuning.offset_hz)
        self._resample_fed = self._resample_made = 0
        self._resample_skip = -(-pad * up // down)  # outputs timed before the first input
        # The RX tick of the padded start from the exact rates: with an approximated up/down
        # (61.44 -> 1 MS/s was 16/983 before factors above 1000 were allowed) scaling the absolute
        # tick by it put a stream at 1.7e9 s 19 hours off. Equal to (origin - pad) // down * up
        # when the ratio is exact.
        self._resample_tick = rescale_ticks(origin - pad, header.rate_hz, rate) + self._resample_skip
        self._resample_next_in = origin
        if pad:
            self._resample_fed = pad
            self._keep(resampler.process(np.zeros(pad, np.complex64)))

    def _keep(self, y: np.ndarray) -> np.ndarray:
        """Account for resampler outputs *y*; return those timed at or after the first input."""
        self._resample_made += y.shape[0]
        drop = min(self._resample_skip, y.shape[0])
        self._resample_skip -= drop
        y = y[drop:]
        self._resample_tick += y.shape[0]
        return y

    def _flush(self) -> np.ndarray:
        """The outputs the filter still holds for the input fed so far (zeros fed past its end)."""
        r = self._resampler
        total = -(-self._resample_fed * r.up // r.down)  # outputs timed before the end of the input
        missing = total - self._resample_made
        if missing <= 0:
            return np.zeros(0, np.complex64)
        # output m needs input index (m*down + delay) // up
        need = ((total - 1) * r.down + r.delay) // r.up + 1 - self._resample_fed
        y = r.process(np.zeros(max(need, 0), np.complex64))[:missing]
        self._resample_fed += max(need, 0)
        return self._keep(y)

    def _close_resampler(self) -> None:
        """Queue the filter's tail (real input, not yet out) and drop the filter."""
        tick = self._resample_tick
        y = self._flush()
        self._resampler = None
        self._resample_key = None
        if y.shape[0] == 0:
            return
        self._expected = tick + y.shape[0]
        if self._start_tick is not None:
            skip = min(max(self._start_tick - tick, 0), y.shape[0])
            y, tick = y[skip:], tick + skip
            if y.shape[0] == 0:
                return
            self._start_tick = self._start_time = None
        out = self.frontend.process(y, tick, self.frontend.center_freq_hz)  # tuned before the filter
        self._queue(_Chunk(tick, self.frontend.to_cpu(out, self.cpu_format), self._rate))

    def _tuning_for(self, source_rate_hz: float, offset_hz: float) -> RxTuning:
        """The plan for this source rate and offset into the RX rate (made again only when one changes)."""
        t = self._tuning
        if t is None or (t.source_rate_hz, t.rx_rate_hz, t.offset_hz) != (source_rate_hz, self._rate, offset_hz):
            t = self._tuning = RxTuning.plan(source_rate_hz, self._rate, offset_hz)
        return t

    def _to_rx_rate(self, header: FrameHeader, x: np.ndarray) -> tuple[int, np.ndarray]:
        """The frame's samples tuned and at the RX rate, and the RX tick of the first of them.

        The offset is mixed in at the frame's own rate, then one filter resamples and cuts to
        the RX band (``frontend.RxTuning``). A filtered frame's outputs lag its input by the
        filter's delay: they come with later frames, or at an end of burst, a time
        discontinuity, or a rate or offset switch (the filter's tail).
        """
        rate = self._rate
        offset = header.center_freq_hz - self.frontend.center_freq_hz
        if self._resampler is not None and ((header.rate_hz, rate, offset) != self._resample_key
                                            or header.time_ticks != self._resample_next_in):
            # Another rate pair or offset, or a loss or time jump in the input: the filter's
            # history belongs to what came before (and its tail goes out first).
            self._close_resampler()
        if header.rate_hz == rate and offset == 0.0:
            return header.time_ticks, x  # the usual case: nothing to do
        tuning = self._tuning_for(header.rate_hz, offset)
        x = tuning.mix(x, header.time_ticks)
        if header.rate_hz == rate and not tuning.band_limit:
            return header.time_ticks, x  # out of the band: zeros
        if self._resampler is None:
            self._open_resampler(header, tuning)
        tick = self._resample_tick
        self._resample_fed += x.shape[0]
        self._resample_next_in = header.time_ticks + x.shape[0]
        y = self._keep(self._resampler.process(x))
        if header.flags & Flag.EOB:
            # the burst ends here: its last samples must not wait for the next burst
            y = np.concatenate([y, self._flush()])
            self._resampler = None
            self._resample_key = None
        return tick, y

    def _drop_backlog(self) -> None:
        """A fresh realtime start: drop the frames stamped before it (see the module docstring).

        Reads what arrives at once after the command (a sender paces its frames, so a backlog
        comes faster than its time stamps advance) and keeps, for ``_pull``, every frame that
        ends after ``bound = max(stamp - (arrival - t_cmd))``: no frame sent after the command
        ends before it. The first frame kept carries no loss from before *bound*.
        """
        clock = self._monotonic
        t_cmd = clock()
        held: list[tuple[FrameHeader, np.ndarray]] = []
        bound_s = -np.inf
        while len(held) < _DRAIN_FRAMES:
            asked = clock()
            left = t_cmd + _DRAIN_S - asked
            if left <= 0:
                break
            got = self.source.recv_frame(left)
            arrived = clock()
            if got is None:
                break
            header = got[0]
            held.append(got)
            # the sender sent this frame at its first sample's time at the earliest, and before
            # it arrived: what it sent after the command is stamped no earlier than this
            bound_s = max(bound_s, header.time_ticks / header.rate_hz - (arrived - t_cmd))
            if arrived - asked >= _WAITED_S:
                break  # it had to be waited for: the backlog is behind
        kept = [f for f in held if (f[0].time_ticks + f[0].num_samps) / f[0].rate_hz > bound_s]
        if len(kept) < len(held):
            log.info("RX: dropped %d frames queued before the start", len(held) - len(kept))
        if kept and kept[0][0].flags & Flag.GAP:
            header, samples = kept[0]
            # only the part of the loss after the bound happened in this stream
            after = max(0, min(header.lost_samps, header.time_ticks - int(np.ceil(bound_s * header.rate_hz))))
            flags = Flag(header.flags) if after else Flag(header.flags) & ~Flag.GAP
            kept[0] = (header._replace(lost_samps=after, flags=flags), samples)
        self._replay = kept

    def _pull(self, deadline: float, metadata: RXMetadata) -> bool:
        """Read one frame into the chunk list; False when the caller must stop filling."""
        if self._replay:
            got = self._replay.pop(0)
        else:
            got = self.source.recv_frame(max(0.0, deadline - time.monotonic()))
        if got is None:
            return False
        header, raw = got
        x = fc32_from_sc16(raw) if header.fmt == Format.SC16 else raw
        self._sync_rate()
        tick, x = self._to_rx_rate(header, x)
        lost = 0
        silence: tuple[int, int] | None = None
        sequence_jump = self._last_seq is not None and header.seq != self._last_seq + 1
        self._last_seq = header.seq
        if self._expected is not None and tick != self._expected:
            jump = tick - self._expected
            if jump > 0 and (header.flags & Flag.GAP or sequence_jump):
                lost = jump
            elif 0 < jump <= _MAX_SILENCE:
                silence = (self._expected, jump)
            elif jump > 0:
                log.warning("RX: the stream jumped %d samples ahead; not filling that much silence", jump)
            else:
                log.warning("RX: time went back %d samples (new stream?); resynchronising", -jump)
                metadata.out_of_sequence = True
        elif header.flags & Flag.GAP:
            lost = round(header.lost_samps * self._rate / header.rate_hz)  # counted at the source's rate
        if sequence_jump and not lost:
            metadata.out_of_sequence = True  # frames reordered or repeated, no samples missing
        self._expected = tick + x.shape[0]
        if lost:
            # reported before the next sample queued (this frame's, or a later one's while the
            # resampler fills)
            before, oos = self._pending_loss or (0, False)
            self._pending_loss = (before + lost, oos or sequence_jump)
        if self._start_tick is not None:
            silence = None
            self._pending_loss = None  # before the commanded start: not part of this stream
        if silence is not None and not lost:
            self._append_silence(*silence)
        if x.shape[0] == 0 and not header.flags & Flag.EOB:
            return True  # the resampler is still filling
        if self._start_tick is not None:
            if tick > self._start_tick:
                # the commanded time passed before its first sample arrived: UHD's late command
                metadata.error_code = RXMetadataErrorCode.late
                metadata.has_time_spec = True
                metadata.time_spec = TimeSpec.from_ticks(tick, self._rate)
                self._start_tick = self._start_time = None
                self._streaming = False
                self._remaining = None
                return False
            skip = min(self._start_tick - tick, x.shape[0])
            x, tick = x[skip:], tick + skip
            if x.shape[0] == 0:
                return True
            self._start_tick = self._start_time = None
        y = self.frontend.process(x, tick, self.frontend.center_freq_hz)  # tuned in _to_rx_rate
        self._queue(_Chunk(tick, self.frontend.to_cpu(y, self.cpu_format), self._rate,
                           bool(header.flags & Flag.SOB), bool(header.flags & Flag.EOB)))
        return True

    def close(self) -> None:
        """Close the frame source."""
        self.source.close()
