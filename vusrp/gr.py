"""GNU Radio interop (``type=gr``): raw fc32 items per message, as gr-zeromq expects.

gr-zeromq's stream blocks (``push_sink``/``pull_source``, ``pub_sink``/``sub_source``,
``rep_sink``/``req_source``, with ``pass_tags=False``) put raw items in each message and
nothing else: no time, rate or frequency. So the receiving side counts samples for the
time (at each rate the items keep the duration they had: a rate change does not move the time)
and takes rate and frequency from the device's settings, and a loss cannot be seen
(the reason vusrp has its own wire format). ``req``/``rep`` follow gr-zeromq's protocol:
the requester sends the number of items it wants as a native 32-bit integer, the replier
answers with at most that many. ``GrSource`` asks for at most ``max_samps`` items: a larger reply
exceeds the socket's ``ZMQ_MAXMSGSIZE``, and libzmq drops the connection instead of delivering
it. Should a replier send more than was asked all the same, a connecting ``req`` source sees
the connection end with no retry (libzmq gives up after such a protocol error): it counts a bad
frame, connects again and asks again (``ZMQ_REQ_RELAXED``). A replier that goes away while a
reply is due is asked again once one is back, without a bad frame (should the first request
still reach it, both replies are taken, in order: items are a stream, and none is dropped).

GNU Radio 3.10's sinks bind and its sources connect, so ``GrSource`` connects and ``GrSink``
binds by default; ``bind=0|1`` reverses either.

``pattern=pub`` sends from an XPUB socket (wire-compatible with GNU Radio's ``sub_source``): it
waits for the first subscriber before sending, so the slow-joiner loss of plain PUB does not
eat the start of the stream, and in lockstep it does not drop at the high-water mark
(``ZMQ_XPUB_NODROP``) but waits, like ``push``. In realtime a full queue drops the message and
counts it in ``stats.lost_samples`` (a subscriber cannot be told: raw items carry no time).
"""

from __future__ import annotations

import itertools
import logging
import struct
import time
from collections.abc import Callable

import numpy as np
import zmq
from zmq.utils.monitor import parse_monitor_message

from .endpoint import EndpointOptions, EndpointStats, close_monitor
from .errors import ConfigError, InputError
from .security import check_bind_address, check_tcp_port, remove_ipc_file
from .types import rescale_ticks
from .wire import Flag, Format, FrameHeader, Kind

__all__ = ["GrSource", "GrSink", "SOURCE_PATTERNS", "SINK_PATTERNS", "GR_SPP"]

log = logging.getLogger(__name__)

SOURCE_PATTERNS = {"pull": zmq.PULL, "sub": zmq.SUB, "req": zmq.REQ}
SINK_PATTERNS = {"push": zmq.PUSH, "pub": zmq.XPUB, "rep": zmq.REP}
GR_SPP = 2048  # items per message we send: fits GNU Radio's default buffers
_ITEM = 8  # bytes per gr_complex
_REQUEST = struct.Struct("=i")  # gr-zeromq sends a native int
_REQUEST_ITEMS = 8192  # items a req source asks for (at most max_samps)
# a req source's connection events: a reply lost with its connection is asked for again
_PEER_EVENTS = zmq.EVENT_HANDSHAKE_SUCCEEDED | zmq.EVENT_DISCONNECTED | zmq.EVENT_CONNECT_RETRIED
# libzmq emits CONNECT_RETRIED right after the DISCONNECTED of a connection that failed (it
# reconnects) and none after a protocol error such as an oversized message (it gives up)
_RETRY_WAIT_MS = 100
_MONITOR_IDS = itertools.count()
# the CURVE authenticator of each bound socket, by id(socket): pyzmq's Socket takes no new
# attributes (an assignment is read as a socket option), and the entry goes when it is closed
_AUTHENTICATORS: dict[int, object] = {}


def _open(context: zmq.Context, kind: int, addr: str, options: EndpointOptions, max_bytes: int) -> zmq.Socket:
    sock = context.socket(kind)
    auth = None
    try:
        sock.linger = options.linger_ms
        if options.hwm is not None:
            sock.sndhwm = sock.rcvhwm = options.hwm
        sock.setsockopt(zmq.MAXMSGSIZE, max_bytes)
        if kind == zmq.SUB:
            sock.setsockopt(zmq.SUBSCRIBE, b"")
        if kind == zmq.XPUB:
            sock.setsockopt(zmq.XPUB_NODROP, 1)  # a full queue shows as EAGAIN: waited on or counted
        if kind == zmq.REQ:
            # a request whose reply was lost with its connection can be made again; no
            # ZMQ_REQ_CORRELATE: a reply to the first request, should one still come, is stream
            # data to keep, not a stale answer to drop
            sock.setsockopt(zmq.REQ_RELAXED, 1)
        if options.curve is not None:
            if options.bind:
                auth = options.curve.configure_server(sock)
            else:
                options.curve.configure_client(sock)
        if options.bind:
            check_bind_address(addr, options.allow_wildcard)
            sock.bind(addr)
        else:
            check_tcp_port(addr)
            sock.connect(addr)
    except zmq.ZMQError as exc:
        _discard(sock, auth)
        raise ConfigError(f"cannot {'bind' if options.bind else 'connect'} {addr}: {exc}") from exc
    except BaseException:
        _discard(sock, auth)
        raise
    if auth is not None:
        _AUTHENTICATORS[id(sock)] = auth
    return sock


def _discard(sock: zmq.Socket, auth) -> None:
    """Close a socket that failed to open, and stop its authenticator (a running one keeps the
    context from terminating: the caller's ``context.term()`` would block for ever)."""
    sock.close(0)
    if auth is not None:
        auth.stop()


def _close(sock: zmq.Socket, linger_ms: int, addr: str, bound: bool) -> None:
    if not sock.closed:
        sock.close(linger_ms)
        if bound:
            remove_ipc_file(addr)
    auth = _AUTHENTICATORS.pop(id(sock), None)
    if auth is not None:
        auth.stop()


class GrSource:
    """Receive raw fc32 messages from a GNU Radio zeromq sink (a frame source for ``RXStreamer``).

    Parameters
    ----------
    addr : str
        ZeroMQ endpoint.
    pattern : str
        ``pull``, ``sub`` or ``req``.
    options : EndpointOptions
        Bind or connect, ``max_samps`` (the largest message accepted, items), high-water mark, CURVE.
    rate_hz, center_freq_hz : callables
        The device's RX rate and frequency, read for every message (raw items carry neither).
    request_items : int
        ``req``: items asked for per request, at most ``options.max_samps`` (a larger reply
        would exceed ``ZMQ_MAXMSGSIZE`` and be dropped with its connection).
    context : zmq.Context, optional
        Default: a context of its own (the shared one for ``inproc://``).
    """

    def __init__(self, addr: str, pattern: str, options: EndpointOptions, *, rate_hz: Callable[[], float],
                 center_freq_hz: Callable[[], float], request_items: int = _REQUEST_ITEMS,
                 context: zmq.Context | None = None) -> None:
        if pattern not in SOURCE_PATTERNS:
            raise ConfigError(f"type=gr receive pattern={pattern!r} must be one of {', '.join(SOURCE_PATTERNS)}")
        if request_items < 1:
            raise ConfigError(f"GrSource: request_items={request_items} must be >= 1")
        self.addr, self.pattern, self.options = addr, pattern, options
        self._rate, self._freq = rate_hz, center_freq_hz
        self._request_items = min(int(request_items), options.max_samps)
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
        self._peers = 0  # req: repliers attached (handshakes minus their disconnections)
        self._monitor: zmq.Socket | None = None
        if pattern == "req" and not addr.startswith("inproc://"):  # inproc has no connection events
            try:
                self._monitor = self._open_monitor()
            except BaseException:
                self.close()
                raise
            self._poller.register(self._monitor, zmq.POLLIN)

    def _open_monitor(self) -> zmq.Socket:
        """A PAIR socket that receives the req socket's connection events (``_PEER_EVENTS``)."""
        monitor_addr = f"inproc://vusrp-gr-req-events-{next(_MONITOR_IDS)}"
        self.socket.monitor(monitor_addr, _PEER_EVENTS)
        monitor = self.context.socket(zmq.PAIR)
        monitor.rcvhwm = 0  # unbounded: libzmq blocks the socket's I/O thread on a full event queue
        monitor.linger = 0
        try:
            monitor.connect(monitor_addr)
        except BaseException:
            monitor.close(0)
            raise
        return monitor

    def _next_event(self) -> int:
        return parse_monitor_message(self._monitor.recv_multipart())["event"]

    def _check_peers(self) -> None:
        """req: read the connection events; ask again for a reply lost with its connection.

        A replier that went while a reply was due is asked again (``ZMQ_REQ_RELAXED``): over a
        connection libzmq retries, it went away; over one it gave up on (no ``CONNECT_RETRIED``),
        a protocol error ended it, the reply over ``ZMQ_MAXMSGSIZE`` being the one a replier
        can cause after the handshake: that is counted as a bad frame and the socket connects
        again (libzmq does not). A bound source cannot tell the two apart (its peers reconnect
        themselves) and asks again without counting.
        """
        monitor = self._monitor
        while monitor.poll(0):
            event = self._next_event()
            if event == zmq.EVENT_HANDSHAKE_SUCCEEDED:
                self._peers += 1
            elif event == zmq.EVENT_DISCONNECTED and self._peers:  # not a failed handshake
                self._peers -= 1
                if self._peers or not self._request_pending or self.socket.poll(0, zmq.POLLIN):
                    continue  # another replier may answer, or the reply came before the end
                self._request_pending = False
                if self.options.bind or (monitor.poll(_RETRY_WAIT_MS)
                                         and self._next_event() == zmq.EVENT_CONNECT_RETRIED):
                    continue
                self.stats.bad_frames += 1
                self.stats.last_error = (f"the connection dropped while a reply was due: a reply over "
                                         f"max_samps={self.max_samps} items exceeds ZMQ_MAXMSGSIZE")
                log.warning("GrSource %s: %s; connecting again", self.addr, self.stats.last_error)
                try:
                    self.socket.disconnect(self.addr)
                except zmq.ZMQError:
                    pass  # already gone with its session
                self.socket.connect(self.addr)

    def _take_ticks(self, items: int) -> int:
        """Count *items* received; return the tick of the first (at the current RX rate)."""
        rate = self._rate()
        if self._ticks_rate_hz is not None and rate != self._ticks_rate_hz:
            # a new rate (set_rx_rate): the items so far keep their duration, so the time
            # goes on where it was instead of jumping by the ratio of the rates
            self._ticks = rescale_ticks(self._ticks, self._ticks_rate_hz, rate)
        self._ticks_rate_hz = rate
        first = self._ticks
        self._ticks += items
        return first

    def start(self) -> None:
        """Nothing to grant: GNU Radio has no flow control beyond the socket's."""

    def discard(self) -> int:
        """Drop what queued before a stream command: only for ``sub`` (a broadcast).

        ``pull`` is flow-controlled (GNU Radio's ``push_sink`` blocks rather than drops), so what
        is queued *is* the stream's start and dropping it would lose samples silently; ``req``
        messages are answers to our requests. The items dropped still count in the time (it
        is the items counted so far), so the next frame's time is its true place in the stream.
        Returns the number of messages dropped.
        """
        dropped = 0
        if self.pattern != "sub":
            return 0
        while self.socket.poll(0, zmq.POLLIN):
            size_bytes = len(self.socket.recv(copy=False))
            dropped += 1
            if size_bytes % _ITEM:
                self._bad_message(size_bytes)
            else:
                self._take_ticks(size_bytes // _ITEM)
        return dropped

    def _bad_message(self, size_bytes: int) -> None:
        self.stats.bad_frames += 1
        self.stats.last_error = f"message of {size_bytes} bytes is not whole fc32 items"
        log.warning("GrSource %s: dropped a %d-byte message (not a multiple of 8)", self.addr, size_bytes)

    def recv_frame(self, timeout_s: float | None = None) -> tuple[FrameHeader, np.ndarray] | None:
        """The next message as a frame (time = items counted so far), or None on timeout."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            if self.pattern == "req" and not self._request_pending:
                self.socket.send(_REQUEST.pack(self._request_items))
                self._request_pending = True
            remaining = -1 if deadline is None else int(max(0.0, deadline - time.monotonic()) * 1000)
            ready = dict(self._poller.poll(remaining))
            if not ready:
                return None
            if self.socket not in ready:  # only connection events
                self._check_peers()
                continue
            message = self.socket.recv(copy=False)
            self._request_pending = False
            body = memoryview(message.buffer)
            if len(body) % _ITEM:
                self._bad_message(len(body))
                continue
            samples = np.frombuffer(body, dtype=np.complex64)
            if samples.size == 0:
                continue
            first_tick = self._take_ticks(samples.size)
            header = FrameHeader(Kind.DATA, Format.FC32, Flag(0), 0, samples.size, self._seq, first_tick, 0,
                                 self._ticks_rate_hz, self._freq())
            self._seq += 1
            self.stats.frames += 1
            self.stats.samples += samples.size
            return header, samples

    def close(self) -> None:
        close_monitor(self.socket, getattr(self, "_monitor", None))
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
        """Send complex64 *samples* as raw messages; return how many went (fewer on timeout).

        Raises ``InputError`` for any other dtype (complex128, real, int16 pairs): gr-zeromq's
        items are fc32, and a silent cast would hide the caller's mistake (as ``TXStreamer.send``
        refuses them).
        """
        samples = np.asarray(samples)
        if samples.dtype != np.complex64:
            raise InputError(f"GrSink.send: type=gr carries complex64 (fc32) items, got {samples.dtype}")
        samples = np.ascontiguousarray(samples).reshape(-1)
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
