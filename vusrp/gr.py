"""GNU Radio interop (``type=gr``): raw fc32 items per message, as gr-zeromq expects.

gr-zeromq's stream blocks (``push_sink``/``pull_source``, ``pub_sink``/``sub_source``,
``rep_sink``/``req_source``, with ``pass_tags=False``) put raw items in each message and
nothing else: no time, rate or frequency. So the receiving side counts samples for the
time (at each rate the items keep the duration they had: a rate change does not move the time)
and takes rate and frequency from the device's settings, and a loss cannot be seen
(the reason vusrp has its own wire format). ``req``/``rep`` follow gr-zeromq's protocol:
the requester sends the number of items it wants as a native 32-bit integer, the replier
answers with at most that many.

GNU Radio 3.10's sinks bind and its sources connect, so ``GrSource`` connects and ``GrSink``
binds by default; ``bind=0|1`` reverses either.

``pattern=pub`` sends from an XPUB socket (wire-compatible with GNU Radio's ``sub_source``): it
waits for the first subscriber before sending, so the slow-joiner loss of plain PUB does not
eat the start of the stream, and in lockstep it does not drop at the high-water mark
(``ZMQ_XPUB_NODROP``) but waits, like ``push``. In realtime a full queue drops the message and
counts it in ``stats.lost_samples`` (a subscriber cannot be told: raw items carry no time).
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Callable

import numpy as np
import zmq

from .endpoint import EndpointOptions, EndpointStats
from .errors import ConfigError
from .security import check_bind_address, remove_ipc_file
from .types import rescale_ticks
from .wire import Flag, Format, FrameHeader, Kind

__all__ = ["GrSource", "GrSink", "SOURCE_PATTERNS", "SINK_PATTERNS", "GR_SPP"]

log = logging.getLogger(__name__)

SOURCE_PATTERNS = {"pull": zmq.PULL, "sub": zmq.SUB, "req": zmq.REQ}
SINK_PATTERNS = {"push": zmq.PUSH, "pub": zmq.XPUB, "rep": zmq.REP}
GR_SPP = 2048  # items per message we send: fits GNU Radio's default buffers
_ITEM = 8  # bytes per gr_complex
_REQUEST = struct.Struct("=i")  # gr-zeromq sends a native int


def _open(context: zmq.Context, kind: int, addr: str, options: EndpointOptions, max_bytes: int) -> zmq.Socket:
    sock = context.socket(kind)
    try:
        sock.linger = options.linger_ms
        if options.hwm is not None:
            sock.sndhwm = sock.rcvhwm = options.hwm
        sock.setsockopt(zmq.MAXMSGSIZE, max_bytes)
        if kind == zmq.SUB:
            sock.setsockopt(zmq.SUBSCRIBE, b"")
        if kind == zmq.XPUB:
            sock.setsockopt(zmq.XPUB_NODROP, 1)  # a full queue shows as EAGAIN: waited on or counted
        if options.curve is not None:
            if options.bind:
                sock._vusrp_auth = options.curve.configure_server(sock)
            else:
                options.curve.configure_client(sock)
        if options.bind:
            check_bind_address(addr, options.allow_wildcard)
            sock.bind(addr)
        else:
            sock.connect(addr)
    except zmq.ZMQError as exc:
        sock.close(0)
        raise ConfigError(f"cannot {'bind' if options.bind else 'connect'} {addr}: {exc}") from exc
    except BaseException:
        sock.close(0)
        raise
    return sock


def _close(sock: zmq.Socket, linger_ms: int, addr: str, bound: bool) -> None:
    if not sock.closed:
        sock.close(linger_ms)
        if bound:
            remove_ipc_file(addr)
    auth = getattr(sock, "_vusrp_auth", None)
    if auth is not None:
        auth.stop()


class GrSource:
    """Receive raw fc32 messages from a GNU Radio zeromq sink (a frame source for ``RXStreamer``)."""

    def __init__(self, addr: str, pattern: str, options: EndpointOptions, *, rate_hz: Callable[[], float],
                 center_freq_hz: Callable[[], float], request_items: int = 8192,
                 context: zmq.Context | None = None) -> None:
        if pattern not in SOURCE_PATTERNS:
            raise ConfigError(f"type=gr receive pattern={pattern!r} must be one of {', '.join(SOURCE_PATTERNS)}")
        self.addr, self.pattern, self.options = addr, pattern, options
        self._rate, self._freq = rate_hz, center_freq_hz
        self._request_items = int(request_items)
        self.stats = EndpointStats()
        self.max_samps = options.max_samps
        # own context (not for inproc): terminating it on close releases every zero-copy buffer
        self._own_context = context is None and not addr.startswith("inproc://")
        self.context = context or (zmq.Context() if self._own_context else zmq.Context.instance())
        try:
            self.socket = _open(self.context, SOURCE_PATTERNS[pattern], addr, options, options.max_samps * _ITEM)
        except BaseException:
            if self._own_context:
                self.context.term()
            raise
        self._poller = zmq.Poller()
        self._poller.register(self.socket, zmq.POLLIN)
        self._ticks = 0
        self._ticks_rate_hz: float | None = None  # the rate _ticks counts at
        self._seq = 0
        self._request_pending = False

    def start(self) -> None:
        """Nothing to grant: GNU Radio has no flow control beyond the socket's."""

    def discard(self) -> int:
        """Drop what queued before a stream command: only for ``sub`` (a broadcast).

        ``pull`` is flow-controlled (GNU Radio's ``push_sink`` blocks rather than drops), so what
        is queued *is* the stream's start and dropping it would lose samples silently; ``req``
        messages are answers to our requests.
        """
        dropped = 0
        if self.pattern != "sub":
            return 0
        while self._poller.poll(0):
            self.socket.recv(copy=False)
            dropped += 1
        return dropped

    def recv_frame(self, timeout_s: float | None = None) -> tuple[FrameHeader, np.ndarray] | None:
        """The next message as a frame (time = items counted so far), or None on timeout."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            if self.pattern == "req" and not self._request_pending:
                self.socket.send(_REQUEST.pack(self._request_items))
                self._request_pending = True
            remaining = -1 if deadline is None else int(max(0.0, deadline - time.monotonic()) * 1000)
            if not self._poller.poll(remaining):
                return None
            message = self.socket.recv(copy=False)
            self._request_pending = False
            body = memoryview(message.buffer)
            if len(body) % _ITEM:
                self.stats.bad_frames += 1
                self.stats.last_error = f"message of {len(body)} bytes is not whole fc32 items"
                log.warning("GrSource %s: dropped a %d-byte message (not a multiple of 8)", self.addr, len(body))
                continue
            samples = np.frombuffer(body, dtype=np.complex64)
            if samples.size == 0:
                continue
            rate = self._rate()
            if self._ticks_rate_hz is not None and rate != self._ticks_rate_hz:
                # a new rate (set_rx_rate): the items so far keep their duration, so the time
                # goes on where it was instead of jumping by the ratio of the rates
                self._ticks = rescale_ticks(self._ticks, self._ticks_rate_hz, rate)
            self._ticks_rate_hz = rate
            header = FrameHeader(Kind.DATA, Format.FC32, Flag(0), 0, samples.size, self._seq, self._ticks, 0,
                                 rate, self._freq())
            self._seq += 1
            self._ticks += samples.size
            self.stats.frames += 1
            self.stats.samples += samples.size
            return header, samples

    def close(self) -> None:
        _close(self.socket, 0, self.addr, self.options.bind)
        if self._own_context:
            self.context.term()


class GrSink:
    """Send raw fc32 messages to a GNU Radio zeromq source (a frame sink for ``TXStreamer``)."""

    def __init__(self, addr: str, pattern: str, options: EndpointOptions, *, rate_hz: float, spp: int = GR_SPP,
                 context: zmq.Context | None = None) -> None:
        if pattern not in SINK_PATTERNS:
            raise ConfigError(f"type=gr send pattern={pattern!r} must be one of {', '.join(SINK_PATTERNS)}")
        self.addr, self.pattern, self.options = addr, pattern, options
        self.rate_hz = float(rate_hz)
        self.center_freq_hz = 0.0
        self.spp = min(int(spp), GR_SPP) if spp else GR_SPP
        self.stats = EndpointStats()
        self.next_ticks = 0
        # own context (not for inproc): terminating it on close releases every zero-copy buffer
        self._own_context = context is None and not addr.startswith("inproc://")
        self.context = context or (zmq.Context() if self._own_context else zmq.Context.instance())
        try:
            self.socket = _open(self.context, SINK_PATTERNS[pattern], addr, options, 4096)
        except BaseException:
            if self._own_context:
                self.context.term()
            raise
        self._pace_origin: tuple[float, int] | None = None
        self.subscribers = 0

    def _take_subscriptions(self, timeout_ms: int) -> None:
        """XPUB: read (un)subscribe notices; wait up to *timeout_ms* for the first one."""
        while self.socket.poll(timeout_ms, zmq.POLLIN):
            timeout_ms = 0
            notice = self.socket.recv()
            if notice[:1] == b"\x01":
                self.subscribers += 1
            elif notice[:1] == b"\x00":
                self.subscribers = max(0, self.subscribers - 1)

    def _pace(self) -> None:
        if self.options.clock != "realtime":
            return
        now = time.monotonic()
        if self._pace_origin is None:
            self._pace_origin = (now, self.next_ticks)
            return
        due = self._pace_origin[0] + (self.next_ticks - self._pace_origin[1]) / self.rate_hz
        if due > now:
            time.sleep(due - now)
        elif now - due > 0.1:
            self.stats.late_frames += 1

    def _wait(self, event: int, deadline: float | None) -> bool:
        remaining = -1 if deadline is None else int(max(0.0, deadline - time.monotonic()) * 1000)
        return bool(self.socket.poll(remaining, event))

    def send(self, samples: np.ndarray, *, time_ticks: int | None = None, sob: bool = False, eob: bool = False,
             timeout_s: float | None = None, owned: bool = False) -> int:
        """Send complex64 *samples* as raw messages; return how many went (fewer on timeout)."""
        samples = np.ascontiguousarray(samples, dtype=np.complex64).reshape(-1)
        if not owned:
            samples = samples.copy()  # sent without copying below: the caller may reuse its buffer
        if time_ticks is not None and time_ticks > self.next_ticks:
            log.debug("GrSink: GNU Radio streams carry no time; a jump of %d samples is not sent",
                      time_ticks - self.next_ticks)
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        sent = 0
        while sent < samples.size:
            limit = self.spp
            if self.pattern == "rep":
                if not self._wait(zmq.POLLIN, deadline):
                    return sent
                request = self.socket.recv()
                if len(request) != _REQUEST.size:
                    self.stats.bad_frames += 1
                    log.warning("GrSink %s: a %d-byte request is not a 32-bit count", self.addr, len(request))
                    self.socket.send(b"")
                    continue
                limit = max(0, min(_REQUEST.unpack(request)[0], self.options.max_samps))
            elif self.pattern == "push" and not self._wait(zmq.POLLOUT, deadline):
                return sent
            elif self.pattern == "pub":
                self._take_subscriptions(0)
                while not self.subscribers:
                    remaining = -1 if deadline is None else int(max(0.0, deadline - time.monotonic()) * 1000)
                    if remaining == 0 and deadline is not None:
                        return sent
                    self._take_subscriptions(remaining)
            count = min(limit, samples.size - sent)
            self._pace()
            chunk = samples[sent:sent + count]
            if self.pattern == "pub":
                if not self._publish(chunk, deadline):
                    return sent
            else:
                self.socket.send(chunk, copy=count * _ITEM < 65536)
            self.stats.frames += 1
            self.stats.samples += count
            self.next_ticks += count
            sent += count
        return sent

    def _publish(self, chunk: np.ndarray, deadline: float | None) -> bool:
        """XPUB send: wait at the high-water mark in lockstep, drop and count in realtime."""
        while True:
            try:
                self.socket.send(chunk, flags=zmq.NOBLOCK, copy=chunk.size * _ITEM < 65536)
                return True
            except zmq.Again:
                if self.options.clock == "realtime":
                    self.stats.lost_samples += chunk.size
                    return True
                if not self._wait(zmq.POLLOUT, deadline):
                    return False

    def close(self) -> None:
        _close(self.socket, self.options.linger_ms, self.addr, self.options.bind)
        if self._own_context:
            self.context.term()
