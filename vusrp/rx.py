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
  a radio hears then: the noise floor.
* Frames at another rate are resampled; frames at another centre frequency appear at the
  offset (see ``frontend``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .frontend import RxFrontEnd, fc32_from_sc16
from .resample import StreamingResampler, rate_ratio
from .types import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec
from .wire import Flag, Format, FrameHeader

__all__ = ["RXStreamer"]

log = logging.getLogger(__name__)
_SILENCE_CHUNK = 1 << 16
_MAX_SILENCE = 1 << 26  # larger forward jumps are a new timeline, not silence


@dataclass
class _Chunk:
    first_tick: int
    samples: np.ndarray  # complex64 after the front end, in the cpu format
    sob: bool = False
    eob: bool = False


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
        Told the time (seconds) of the next sample after each ``recv`` (the lockstep clock).
    """

    def __init__(self, source, stream_args: StreamArgs, frontend: RxFrontEnd,
                 on_time: Callable[[float], None] | None = None) -> None:
        self.source = source
        self.stream_args = stream_args
        self.cpu_format = stream_args.cpu_format
        self.frontend = frontend
        self._on_time = on_time
        self._streaming = False
        self._remaining: int | None = None  # num_done / num_more countdown
        self._start_tick: int | None = None
        self._chunks: list[_Chunk] = []
        self._expected: int | None = None  # next tick (at the RX rate)
        self._last_seq: int | None = None
        self._overflow: tuple[int, int, bool] | None = None  # (lost, tick of next good sample, out of sequence)
        self._bad_seen = 0
        self._resampler: StreamingResampler | None = None
        self._resample_key: tuple[float, float] | None = None
        self.overflows = 0
        self.lost_samples = 0
        spp = 0
        for item in (stream_args.args or "").split(","):
            if item.strip().startswith("spp="):
                spp = int(item.split("=", 1)[1])
        self.spp = spp or 2040

    # UHD API -----------------------------------------------------------------------
    def get_max_num_samps(self) -> int:
        """Samples per packet (UHD's ``get_max_num_samps``)."""
        return self.spp

    def get_num_channels(self) -> int:
        """Always 1."""
        return 1

    def issue_stream_cmd(self, cmd: StreamCMD) -> None:
        """Start, stop, or take a fixed number of samples (UHD's stream modes)."""
        mode = StreamMode(cmd.stream_mode)
        if mode == StreamMode.stop_cont:
            self._streaming = False
            self._remaining = None
            return
        if not self._streaming:
            # A fresh start: what queued while stopped is not an overflow.
            self._chunks.clear()
            self.source.discard()
            self._expected = None
            self._last_seq = None
        self._streaming = True
        self.source.start()
        self._remaining = None if mode == StreamMode.start_cont else int(cmd.num_samps)
        self._start_tick = None if cmd.stream_now else cmd.time_spec.to_ticks(self.frontend.rate_hz)

    def recv(self, buffer: np.ndarray, metadata: RXMetadata, timeout: float = 0.1) -> int:
        """Fill *buffer* with samples; return how many (UHD's ``recv``)."""
        metadata.reset()
        if self._overflow is not None:
            lost, next_tick, out_of_sequence = self._overflow
            self._overflow = None
            self._report_overflow(metadata, lost, next_tick, out_of_sequence)
            return 0
        if self._new_bad_frames():
            metadata.error_code = RXMetadataErrorCode.bad_packet
            return 0
        if not self._streaming:
            time.sleep(max(0.0, min(timeout, 1.0)))
            metadata.error_code = RXMetadataErrorCode.timeout
            return 0
        out = buffer.reshape(-1) if self.cpu_format == "fc32" else buffer.reshape(-1, 2)
        want = out.shape[0] if self._remaining is None else min(out.shape[0], self._remaining)
        deadline = time.monotonic() + timeout
        filled = 0
        while filled < want:
            if not self._chunks:
                if not self._pull(deadline, metadata, filled):
                    break
                continue
            chunk = self._chunks[0]
            take = min(want - filled, chunk.samples.shape[0])
            if filled == 0:
                metadata.has_time_spec = True
                metadata.time_spec = TimeSpec.from_ticks(chunk.first_tick, self.frontend.rate_hz)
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
            if self._remaining == 0:
                metadata.end_of_burst = True
                self._streaming = False
                self._remaining = None
        if filled and self._on_time is not None:
            self._on_time((metadata.time_spec.to_ticks(self.frontend.rate_hz) + filled) / self.frontend.rate_hz)
        return filled

    # internals ---------------------------------------------------------------------
    def _new_bad_frames(self) -> bool:
        """True (once) when the source dropped malformed frames since the last report."""
        bad = getattr(getattr(self.source, "stats", None), "bad_frames", 0)
        if bad > self._bad_seen:
            self._bad_seen = bad
            return True
        return False

    def _report_overflow(self, metadata: RXMetadata, lost: int, next_tick: int, out_of_sequence: bool) -> None:
        metadata.error_code = RXMetadataErrorCode.overflow
        metadata.lost_samples = lost
        metadata.out_of_sequence = out_of_sequence
        metadata.has_time_spec = True
        metadata.time_spec = TimeSpec.from_ticks(next_tick, self.frontend.rate_hz)

    def _append_silence(self, first_tick: int, count: int) -> None:
        """What the radio hears while the transmitter is silent: the noise floor."""
        for offset in range(0, count, _SILENCE_CHUNK):
            n = min(_SILENCE_CHUNK, count - offset)
            y = self.frontend.process(np.zeros(n, np.complex64), first_tick + offset, self.frontend.center_freq_hz)
            self._chunks.append(_Chunk(first_tick + offset, self.frontend.to_cpu(y, self.cpu_format)))

    def _to_rx_rate(self, header: FrameHeader, x: np.ndarray) -> tuple[int, np.ndarray]:
        rate = self.frontend.rate_hz
        if header.rate_hz == rate:
            self._resampler = None
            return header.time_ticks, x
        key = (header.rate_hz, rate)
        if self._resample_key != key:
            up, down = rate_ratio(header.rate_hz, rate)
            if abs(up / down - rate / header.rate_hz) > 1e-9 * rate / header.rate_hz:
                log.warning("resampling %g -> %g Hz approximated as %d/%d", header.rate_hz, rate, up, down)
            self._resampler = StreamingResampler(up, down)
            self._resample_key = key
            self._resample_origin = header.time_ticks
        y = self._resampler.process(x)
        up, down = self._resampler.up, self._resampler.down
        # output index of the resampler -> tick at the RX rate
        origin_in = self._resample_origin
        produced_before = self._resampler._next_out - y.shape[0]
        return (origin_in * up) // down + produced_before, y

    def _pull(self, deadline: float, metadata: RXMetadata, filled: int) -> bool:
        """Read one frame into the chunk list; False when the caller must stop filling."""
        remaining = max(0.0, deadline - time.monotonic())
        got = self.source.recv_frame(remaining)
        if got is None:
            return False
        header, raw = got
        x = fc32_from_sc16(raw) if header.fmt == Format.SC16 else raw
        tick, x = self._to_rx_rate(header, x)
        if x.shape[0] == 0 and not header.flags & Flag.EOB:
            return True  # the resampler is still filling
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
            lost = header.lost_samps
        if sequence_jump and not lost:
            metadata.out_of_sequence = True  # frames reordered or repeated, no samples missing
        self._expected = tick + x.shape[0]
        if self._start_tick is not None:
            silence = None
            if tick > self._start_tick:
                # the commanded time passed before its first sample arrived: UHD's late command
                metadata.error_code = RXMetadataErrorCode.late
                metadata.has_time_spec = True
                metadata.time_spec = TimeSpec.from_ticks(tick, self.frontend.rate_hz)
                self._start_tick = None
                self._streaming = False
                self._remaining = None
                return False
            skip = min(self._start_tick - tick, x.shape[0])
            x, tick = x[skip:], tick + skip
            if x.shape[0] == 0:
                return True
            self._start_tick = None
        if silence is not None and not lost:
            self._append_silence(*silence)
        y = self.frontend.process(x, tick, header.center_freq_hz)
        chunk = _Chunk(tick, self.frontend.to_cpu(y, self.cpu_format), bool(header.flags & Flag.SOB),
                       bool(header.flags & Flag.EOB))
        self._chunks.append(chunk)
        if lost:
            self.overflows += 1
            self.lost_samples += lost
            if filled:
                self._overflow = (lost, tick, sequence_jump)
            else:
                self._report_overflow(metadata, lost, tick, sequence_jump)
            return False
        return True

    def close(self) -> None:
        """Close the frame source."""
        self.source.close()
