"""``TXStreamer``: UHD's ``tx_streamer`` over any frame sink (vusrp, GNU Radio, SigMF).

A *frame sink* has ``send(samples, *, time_ticks, sob, eob, timeout_s, owned) -> int``
(``endpoint.StreamSender`` is one), ``rate_hz``/``center_freq_hz`` attributes, ``stats``
and ``close()``; optionally ``next_ticks`` (the time after the last sample sent, in samples)
and ``set_rate(rate_hz)``, which changes the rate keeping that time continuous.

A burst timed before the stream's time (``next_ticks``; after ``set_time_now``, the device's
"now") is late: as a USRP does, it is dropped, with the rest of its burst up to its end of
burst, and reported by ``recv_async_msg`` as ``time_error``; ``send`` still returns every
sample (UHD's host hands them to the radio, which drops them). A stream cannot go back in time.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable

import numpy as np

from .errors import InputError
from .frontend import TxFrontEnd
from .types import StreamArgs, TimeSpec, TXAsyncMetadata, TXMetadata, TXMetadataEventCode, rescale_ticks

__all__ = ["TXStreamer"]


class TXStreamer:
    """Send samples to a frame sink with UHD's ``send`` semantics.

    Parameters
    ----------
    sink
        The frame sink.
    stream_args : StreamArgs
        ``cpu_format`` ``fc32`` (complex64) or ``sc16`` (int16 (n, 2)).
    frontend : TxFrontEnd
        The transmit chain (gain, clipping).
    rate_hz, center_freq_hz : callables
        Read the device's current TX rate and frequency at every send.
    on_time : callable
        Told the time (a :class:`TimeSpec`) after the last sample sent (the lockstep clock).
    clock : DeviceClock, optional
        The device clock (``now()``, ``sets``). After ``set_time_now`` the next untimed burst
        goes out at the new time (UHD's "now"), not at the sink's sample count, and a sink's
        realtime pacing is re-anchored there (it would otherwise wait out the jump).
    """

    def __init__(self, sink, stream_args: StreamArgs, frontend: TxFrontEnd, rate_hz: Callable[[], float],
                 center_freq_hz: Callable[[], float], on_time: Callable[[TimeSpec], None] | None = None,
                 clock=None) -> None:
        self.sink = sink
        self.stream_args = stream_args
        self.cpu_format = stream_args.cpu_format
        self.frontend = frontend
        self._rate = rate_hz
        self._freq = center_freq_hz
        self._on_time = on_time
        self._events: collections.deque[TXAsyncMetadata] = collections.deque(maxlen=1024)
        self._late_seen = 0
        self._clock = clock
        self._clock_sets = 0  # a set_time_now before the stream existed counts too
        self._in_burst = False  # inside a burst (sent without EOB): untimed sends continue it
        self._dropping_burst = False  # a late burst is being dropped, up to its EOB (UHD: next_burst)
        self.late_bursts = 0  # bursts dropped as late (each one time_error)
        self.late_samples = 0  # samples dropped with them

    def get_max_num_samps(self) -> int:
        """Samples per packet (the sink's frame size)."""
        return int(getattr(self.sink, "spp", 2040))

    def get_num_channels(self) -> int:
        """Always 1."""
        return 1

    def send(self, buffer: np.ndarray, metadata: TXMetadata, timeout: float = 0.1) -> int:
        """Send *buffer*; return the number of samples sent (UHD's ``send``).

        In lockstep, fewer than all samples are sent only when the receiver grants no
        credit within *timeout*, or has gone and takes nothing within it. A late burst (timed
        before the stream's time) is dropped and reported as ``time_error``; its samples count
        as sent, as UHD's do (the radio drops them, not the host).
        """
        if self.cpu_format == "fc32":
            if buffer.dtype != np.complex64:
                raise InputError(f"send: an fc32 stream takes complex64 buffers, got {buffer.dtype}")
            samples = buffer.reshape(-1)
        else:
            if buffer.dtype != np.int16 or buffer.size % 2:
                raise InputError(f"send: an sc16 stream takes int16 (n, 2) buffers, got {buffer.dtype} {buffer.shape}")
            samples = buffer.reshape(-1, 2)
        wire = self.frontend.process(samples, self.cpu_format)
        rate = self._rate()
        if rate != self.sink.rate_hz:
            self._set_sink_rate(rate)
        self.sink.center_freq_hz = self._freq()
        ticks = metadata.time_spec.to_ticks(self.sink.rate_hz) if metadata.has_time_spec else None
        # the earliest tick a timed send may start at: where the stream is, or "now" after a set
        earliest_ticks: int | None = getattr(self.sink, "next_ticks", None)
        clock = self._clock
        # a set_time_now takes effect at a burst start or a timed send (an untimed send inside a
        # burst goes on where the stream is, paced as it was); an untimed burst then goes out
        # "now" (a stream cannot move back: after a set backwards it goes on at its own time)
        if clock is not None and clock.sets != self._clock_sets and (
                not self._in_burst or metadata.has_time_spec or metadata.start_of_burst):
            self._clock_sets = clock.sets
            now_ticks = clock.now().to_ticks(self.sink.rate_hz)
            timed = ticks is not None
            # the device time moved (UHD's set_time_now): a timed burst is late only before it
            earliest_ticks = now_ticks
            if ticks is None:
                ticks = max(int(getattr(self.sink, "next_ticks", 0)), now_ticks)
            anchor = getattr(self.sink, "anchor_pacing", None)
            if anchor is not None:
                # due now: the set time for a timed send (stamped in device time), else where the
                # untimed burst really goes (the set time, or the stream's own if that is later)
                anchor(now_ticks if timed else ticks)
        if metadata.start_of_burst or metadata.has_time_spec:
            self._dropping_burst = False  # a new burst, or a new time within one: judged afresh
        if metadata.has_time_spec and earliest_ticks is not None and ticks < earliest_ticks:
            self._drop_late(samples.shape[0], metadata, earliest_ticks)
            return samples.shape[0]
        if self._dropping_burst:
            self.late_samples += samples.shape[0]  # the rest of a late burst (UHD: until its EOB)
            if metadata.end_of_burst:
                self._dropping_burst = False
                self._in_burst = False
            return samples.shape[0]
        sent = self.sink.send(wire, time_ticks=ticks, sob=metadata.start_of_burst, eob=metadata.end_of_burst,
                              timeout_s=timeout, owned=True)
        if sent == samples.shape[0]:
            self._in_burst = not metadata.end_of_burst
        stats = getattr(self.sink, "stats", None)
        late = getattr(stats, "late_frames", 0)
        if late > self._late_seen:
            self._late_seen = late
            self._events.append(TXAsyncMetadata(event_code=TXMetadataEventCode.underflow, has_time_spec=True,
                                                time_spec=self._now()))
        if metadata.end_of_burst and sent == samples.shape[0]:
            self._events.append(TXAsyncMetadata(event_code=TXMetadataEventCode.burst_ack, has_time_spec=True,
                                                time_spec=self._now()))
        if self._on_time is not None:
            self._on_time(TimeSpec.from_ticks(self.sink.next_ticks, self.sink.rate_hz))
        return sent

    def _drop_late(self, num_samps: int, metadata: TXMetadata, earliest_ticks: int) -> None:
        """Drop a send timed before *earliest_ticks* and queue UHD's ``time_error`` event.

        The event's ``time_spec`` is the stream's time when the late burst came (the device
        time at which a radio finds it late). The rest of the burst is dropped too.
        """
        self.late_bursts += 1
        self.late_samples += num_samps
        self._dropping_burst = not metadata.end_of_burst
        self._in_burst = not metadata.end_of_burst
        self._events.append(TXAsyncMetadata(event_code=TXMetadataEventCode.time_error, has_time_spec=True,
                                            time_spec=TimeSpec.from_ticks(earliest_ticks, self.sink.rate_hz)))

    def _set_sink_rate(self, rate_hz: float) -> None:
        """Give the sink a new rate (``set_tx_rate``) without moving the stream back or forth in time.

        The sink counts ``next_ticks`` at its old rate: left as it is, the next frame would be
        stamped with that count read at the new rate (half the time after doubling the rate).
        A sink with ``set_rate`` (``StreamSender``: it re-anchors its pacing too) does it itself.
        """
        sink = self.sink
        set_rate = getattr(sink, "set_rate", None)
        if set_rate is not None:
            set_rate(rate_hz)
            return
        ticks = getattr(sink, "next_ticks", None)
        if ticks is not None:
            sink.next_ticks = rescale_ticks(ticks, sink.rate_hz, rate_hz)
        sink.rate_hz = rate_hz

    def _now(self) -> TimeSpec:
        return TimeSpec.from_ticks(getattr(self.sink, "next_ticks", 0), self.sink.rate_hz)

    def recv_async_msg(self, async_metadata: TXAsyncMetadata, timeout: float = 0.1) -> bool:
        """Fill *async_metadata* with the next TX event (burst ack, underflow, time error); False if none."""
        deadline = time.monotonic() + timeout
        while not self._events:
            if time.monotonic() >= deadline:
                return False
            time.sleep(min(0.01, timeout))
        event = self._events.popleft()
        async_metadata.channel = event.channel
        async_metadata.has_time_spec = event.has_time_spec
        async_metadata.time_spec = event.time_spec
        async_metadata.event_code = event.event_code
        return True

    def close(self) -> None:
        """Close the sink (flushing what is queued)."""
        self.sink.close()
