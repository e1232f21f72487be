"""Transport endpoints: ``StreamSender`` and ``StreamReceiver`` over ZeroMQ DEALER sockets.

One sender feeds one receiver over one address (``tcp://``, ``ipc://``, ``inproc://``).
Data frames travel downstream; the receiver returns ``CREDIT`` frames upstream.

Clocks (the sender's ``clock`` decides):

``lockstep``
    The sender sends only what the receiver has granted (credit-based flow control):
    nothing is dropped, memory stays bounded by the receiver's window, and the pair runs
    as fast as the consumer pulls. Frame boundaries may differ between runs, the sample
    stream never does.
``realtime``
    The sender paces frames by the wall clock at the sample rate and never blocks: when
    the receiver's queue is full (the high-water mark) the frame is dropped, the drop is
    counted, and the next frame that gets through carries ``GAP`` and the exact
    ``lost_samps``, so the receiver reports an overflow with the exact count, like UHD.
    When the dropped frame ended a burst (or the stream ends at ``close`` with a loss not yet
    reported), an empty frame flagged ``GAP`` and ``EOB`` carries the loss instead; it is
    retried before the next frame, in ``wait_acknowledged`` and in ``close`` (up to the
    linger time), so the receiver always learns the count and sees the end of the burst.

A lockstep ``send`` never blocks past its ``timeout_s``: not for credit, and not for room to
queue a frame either (a DEALER whose receiver has gone has no peer to queue to). A receiver
outlives its senders: when one goes (the socket's connection events say so, read only while
no frame is waiting), the next to connect gets a fresh window, so a restarted TX streams again.
One sender at a time: two attached at once share the credit round-robin.

The receiver always grants credit, so it works with either kind of sender. On a frame with
``EOB`` it returns its credit at once in a ``CREDIT`` frame flagged ``EOB`` (the end-of-burst
acknowledgement); ``StreamSender.close`` waits for the acknowledgement of its last burst (up
to ``linger_ms``) before closing, so a TX process that exits right after its last ``send``
loses nothing (closing a TCP socket with unread credit in the kernel would reset the
connection and discard the samples still in flight). A middle
process (the channel emulator) reuses both classes: a ``StreamReceiver`` per upstream TX,
a ``StreamSender`` per downstream RX (see README.md, "Virtual USRPs").
"""

from __future__ import annotations

import itertools
import logging
import time
from dataclasses import dataclass, field

import numpy as np
import zmq
from zmq.utils.monitor import parse_monitor_message

from .errors import ConfigError, FrameError
from .security import CurveKeys, check_bind_address, remove_ipc_file
from .types import rescale_ticks
from .wire import (FORMAT_NAMES, HEADER, HEADER_SIZE, MAGIC, VERSION, VERSION_INLINE, Flag, Format, FrameHeader, Kind,
                   decode_parts, sample_bytes)

__all__ = [
    "EndpointOptions",
    "EndpointStats",
    "StreamSender",
    "StreamReceiver",
    "DEFAULT_SPP",
    "DEFAULT_WINDOW",
    "DEFAULT_MAX_SAMPS",
    "DEFAULT_INLINE_BYTES",
    "ACK_DRAIN_BURSTS",
    "close_monitor",
]

log = logging.getLogger(__name__)

DEFAULT_SPP = 16384  # samples per data frame
DEFAULT_WINDOW = 1 << 22  # lockstep credit window in samples (32 MiB of fc32 in flight at most)
DEFAULT_MAX_SAMPS = 1 << 21  # largest frame a receiver accepts (ZMQ_MAXMSGSIZE follows from it)
# a sender that never runs short of credit reads its EOB acknowledgements once this many are
# outstanding, well before they fill its receive queue (a lockstep high-water mark of 1000)
ACK_DRAIN_BURSTS = 256
_REALTIME_HWM = 8  # frames queued per direction before a realtime sender drops
_RETRY_GRANT_MS = 50  # how often a receiver retries a grant that found no sender attached
_MONITOR_IDS = itertools.count()
# the receiver's connection events: a sender attached, a handshake failed, a connection ended
_PEER_EVENTS = (zmq.EVENT_HANDSHAKE_SUCCEEDED | zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
                | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_AUTH)
DEFAULT_INLINE_BYTES = 16384  # frames with at most this many sample bytes go inline (one part; docs/wire.md)
_PACK = HEADER.pack
_DATA, _CREDIT = int(Kind.DATA), int(Kind.CREDIT)
_SOB, _EOB, _GAP, _INLINE = int(Flag.SOB), int(Flag.EOB), int(Flag.GAP), int(Flag.INLINE)
# plain ints: an OR of pyzmq's flag enums costs about 0.7 us (enum.Flag.__or__), per frame on the hot path
_SNDMORE, _NOBLOCK = int(zmq.SNDMORE), int(zmq.NOBLOCK)
_NOBLOCK_SNDMORE = _NOBLOCK | _SNDMORE
_Again = zmq.Again
# receive timeouts (ms) a receiver waits in, longest first: a wait of any length becomes a few of these,
# so ZMQ_RCVTIMEO (a system call to set) stays the same from one call to the next
_WAIT_STEPS_MS = (1000, 500, 200, 100, 50, 20, 10, 5, 2, 1)
# a CREDIT frame is this header with num_samps and flags filled in (what encode_frame writes for
# FrameHeader(kind=CREDIT, flags=..., num_samps=...); tests/test_vusrp_endpoint_fastpath.py checks it)
_CREDIT_FMT, _CREDIT_RATE = int(Format.FC32), 1.0
_BACKEND_SEND = zmq.backend.Socket.send
_SUGAR_SEND = zmq.Socket.send


def close_monitor(sock: zmq.Socket, monitor: zmq.Socket | None) -> None:
    """Stop *sock*'s connection-event monitor and close its PAIR socket *monitor* (None: nothing).

    Done before *sock* itself is closed: its context ends only once all its sockets are.
    """
    if monitor is None or monitor.closed:
        return
    try:
        sock.disable_monitor()
    except zmq.ZMQError:
        pass
    monitor.close(0)


def _send_method(sock: zmq.Socket):
    """*sock*'s ``send``, without pyzmq's Python-level wrapper where that wrapper is pyzmq's own.

    ``zmq.Socket.send`` only adds the ``routing_id`` and ``group`` arguments (for draft socket
    types) before calling the compiled ``send``; calling the compiled one directly saves about
    0.7-0.9 us per call, which is per message part on the hot path. A socket class that overrides
    ``send`` keeps its own.
    """
    if type(sock).send is _SUGAR_SEND and isinstance(sock, zmq.backend.Socket):
        return _BACKEND_SEND.__get__(sock, type(sock))
    return sock.send


@dataclass(frozen=True)
class EndpointOptions:
    """How an endpoint opens its socket.

    Attributes
    ----------
    bind : bool
        Bind (server) or connect (client).
    clock : str
        ``lockstep`` or ``realtime`` (see the module docstring).
    max_samps : int
        Largest data frame accepted, in samples.
    hwm : int | None
        ZeroMQ high-water mark in messages (default: 8 in realtime, 1000 in lockstep).
    allow_wildcard : bool
        Permit binding every interface.
    curve : CurveKeys | None
        CURVE keys (the binding end is the server).
    linger_ms : int
        How long ``close`` waits to deliver queued frames.
    """

    bind: bool = False
    clock: str = "lockstep"
    max_samps: int = DEFAULT_MAX_SAMPS
    hwm: int | None = None
    allow_wildcard: bool = False
    curve: CurveKeys | None = None
    linger_ms: int = 2000

    def __post_init__(self) -> None:
        if self.clock not in ("lockstep", "realtime"):
            raise ConfigError(f"clock={self.clock!r} must be lockstep or realtime")
        if not 1 <= self.max_samps <= (1 << 24):
            raise ConfigError(f"max_samps={self.max_samps} must be within [1, 2**24]")


@dataclass
class EndpointStats:
    """Counters of one endpoint (all exact)."""

    frames: int = 0
    samples: int = 0
    bad_frames: int = 0
    lost_samples: int = 0
    out_of_sequence: int = 0
    credits: int = 0
    late_frames: int = 0
    last_error: str = ""


@dataclass
class _Socket:
    addr: str
    options: EndpointOptions
    context: zmq.Context | None = None
    socket: zmq.Socket = field(init=False)
    stats: EndpointStats = field(init=False, default_factory=EndpointStats)

    def _open(self, receive_limit_bytes: int) -> None:
        opts = self.options
        ctx = self.context
        if ctx is None:
            # Own context per endpoint (inproc needs the shared one): CURVE's ZAP handler is per
            # context, and terminating our own context on close guarantees that libzmq holds no
            # zero-copy sample buffer any more (else exiting with frames queued can crash).
            self._own_context = not self.addr.startswith("inproc://")
            ctx = zmq.Context() if self._own_context else zmq.Context.instance()
        else:
            self._own_context = False
        self.context = ctx
        sock = ctx.socket(zmq.DEALER)
        self._auth = None
        try:
            sock.linger = opts.linger_ms
            hwm = opts.hwm if opts.hwm is not None else (_REALTIME_HWM if opts.clock == "realtime" else 1000)
            sock.sndhwm = hwm
            sock.rcvhwm = hwm
            # A bound on each message *part* (libzmq disconnects a peer that sends a larger one),
            # not on a message: libzmq assembles all the parts of a message before delivering any,
            # so a peer that can connect can still make this socket hold many parts of up to the
            # limit each. The defence against untrusted peers is that they cannot connect:
            # loopback binds by default, CURVE otherwise (docs/wire.md, "Message size").
            sock.setsockopt(zmq.MAXMSGSIZE, receive_limit_bytes)
            if opts.curve is not None:
                if opts.bind:
                    self._auth = opts.curve.configure_server(sock)
                else:
                    opts.curve.configure_client(sock)
            if opts.bind:
                check_bind_address(self.addr, opts.allow_wildcard)
                try:
                    sock.bind(self.addr)
                except zmq.ZMQError as exc:
                    raise ConfigError(f"cannot bind {self.addr}: {exc}") from exc
            else:
                try:
                    sock.connect(self.addr)
                except zmq.ZMQError as exc:
                    raise ConfigError(f"cannot connect {self.addr}: {exc}") from exc
        except BaseException:
            sock.close(0)
            if self._auth is not None:
                self._auth.stop()
            if self._own_context:
                ctx.term()
            raise
        self.socket = sock
        self._send = _send_method(sock)
        self._poller = zmq.Poller()
        self._poller.register(sock, zmq.POLLIN)

    def _recv_parts(self, flags: int = 0) -> tuple:
        """One message as ``(first, second)`` (``second`` None for one part), both zero-copy.

        Whether a part follows is read from the part (``zmq.Frame.more``), not the socket
        (``getsockopt(RCVMORE)`` costs about 1.2 us). A message of more than two parts is read
        to its end and refused.

        Raises
        ------
        zmq.Again
            Nothing arrived (``NOBLOCK``, or the receive timeout passed).
        FrameError
            The message had more than two parts.
        """
        recv = self.socket.recv
        first = recv(flags, copy=False)
        if not first.more:
            return first, None
        second = recv(copy=False)
        if second.more:
            self._refuse_rest(second)
        return first, second

    def _refuse_rest(self, second) -> None:
        """Read the rest of a message of more than two parts and raise ``FrameError``."""
        parts = 3
        while self.socket.recv(copy=False).more:
            parts += 1
        raise FrameError(f"frame has {parts} parts, expected 1 or 2")

    def _bad(self, what: str) -> None:
        self.stats.bad_frames += 1
        self.stats.last_error = what
        log.warning("%s %s: dropped a malformed frame (%s); %d dropped so far",
                    type(self).__name__, self.addr, what, self.stats.bad_frames)

    def close(self, linger_ms: int | None = None) -> None:
        """Close the socket (waiting up to *linger_ms* to deliver what is queued)."""
        sock = getattr(self, "socket", None)
        if sock is None or sock.closed:
            return
        sock.close(self.options.linger_ms if linger_ms is None else linger_ms)
        if self.options.bind:
            remove_ipc_file(self.addr)
        if self._auth is not None:
            self._auth.stop()
        if self._own_context:
            self.context.term()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class StreamSender(_Socket):
    """Sends a sample stream as vusrp data frames (binds by default).

    Parameters
    ----------
    addr : str
        ZeroMQ endpoint.
    options : EndpointOptions
        Default: bind, lockstep.
    rate_hz, center_freq_hz : float
        Written into every header (change with ``rate_hz``/``center_freq_hz`` attributes; a new
        ``rate_hz`` mid-stream keeps the stream time continuous, see ``set_rate``).
    fmt : str
        ``fc32`` or ``sc16``.
    stream_id : int
        Written into every header.
    spp : int
        Samples per frame at most.
    inline_bytes : int
        Frames whose samples take at most this many bytes are sent inline (header and
        samples in one part, wire version 2); larger ones in two parts, the samples
        zero-copy. 0: never inline (what a receiver from before wire version 2 needs).
    """

    def __init__(self, addr: str, options: EndpointOptions | None = None, *, rate_hz: float = 1e6,
                 center_freq_hz: float = 0.0, fmt: str = "fc32", stream_id: int = 0, spp: int = DEFAULT_SPP,
                 context: zmq.Context | None = None, inline_bytes: int = DEFAULT_INLINE_BYTES) -> None:
        super().__init__(addr, options or EndpointOptions(bind=True), context)
        if fmt not in FORMAT_NAMES:
            raise ConfigError(f"fmt={fmt!r} must be fc32 or sc16")
        if not 1 <= spp <= self.options.max_samps:
            raise ConfigError(f"spp={spp} must be within [1, {self.options.max_samps}]")
        if not rate_hz > 0:
            raise ConfigError(f"rate_hz={rate_hz} must be > 0")
        if inline_bytes < 0:
            raise ConfigError(f"inline_bytes={inline_bytes} must be >= 0")
        self.fmt = FORMAT_NAMES[fmt]
        self.inline_bytes = int(inline_bytes)
        # frames of up to this many samples go inline (-1: none, not even an empty one)
        self._inline_samps = self.inline_bytes // sample_bytes(self.fmt) if self.inline_bytes else -1
        self._rate_hz = float(rate_hz)
        self.center_freq_hz = float(center_freq_hz)
        self.stream_id = int(stream_id)
        self.spp = int(spp)
        self.credit = 0
        self.next_ticks = 0
        self._seq = 0
        # samples dropped and not yet reported downstream (realtime: at the high-water mark;
        # lockstep: set by the caller, the channel emulator's detached receiver); the next frame carries GAP
        self._pending_lost = 0
        # realtime: (time_ticks, lost_samps) of the empty GAP+EOB frame that ends a burst whose
        # last frame was dropped, until it gets through (its loss is part of _pending_lost)
        self._eob_owed: tuple[int, int] | None = None
        self._pace_origin: tuple[float, int] | None = None
        self._realtime = self.options.clock == "realtime"
        self.bursts_sent = 0  # frames sent with EOB
        self.bursts_acked = 0  # EOB acknowledgements received
        # A sender only ever receives 56-byte credit frames; the limit leaves room for the CURVE
        # handshake's commands, which libzmq also holds to ZMQ_MAXMSGSIZE.
        self._open(4096)

    @property
    def realtime(self) -> bool:
        return self.options.clock == "realtime"

    @property
    def rate_hz(self) -> float:
        """The sample rate written into every header; setting it calls ``set_rate``."""
        return self._rate_hz

    @rate_hz.setter
    def rate_hz(self, rate_hz: float) -> None:
        self.set_rate(rate_hz)

    def set_rate(self, rate_hz: float) -> None:
        """Change the sample rate without moving the stream in time.

        ``next_ticks`` counts samples at the old rate; it is rescaled to the new one (rounded to
        the nearest sample), so the next frame is stamped with the time the last one ended,
        not a time that the old count reads at the new rate. Realtime pacing is re-anchored at
        that point: the next frame is due when it was due before the change.

        Raises
        ------
        ConfigError
            For a rate that is not finite and > 0.
        """
        rate_hz = float(rate_hz)
        if not 0.0 < rate_hz < float("inf"):
            raise ConfigError(f"rate_hz={rate_hz} must be finite and > 0")
        old = self._rate_hz
        if rate_hz == old:
            return
        ticks = self.next_ticks
        new_ticks = rescale_ticks(ticks, old, rate_hz)
        if self._pace_origin is not None:
            wall0, ticks0 = self._pace_origin
            self._pace_origin = (wall0 + (ticks - ticks0) / old, new_ticks)
        if self._eob_owed is not None:
            owed_ticks, lost = self._eob_owed
            self._eob_owed = (rescale_ticks(owed_ticks, old, rate_hz), lost)
        self.next_ticks = new_ticks
        self._rate_hz = rate_hz

    def _take_credit(self, timeout_ms: int, need: int = 0) -> None:
        """Read credit frames; wait up to *timeout_ms* for the first one (0: just drain, -1: forever).

        With *need*, stop reading once the credit reaches it: a queued grant is then read when
        the credit next runs short, and the read that would find the queue empty, a ``zmq.Again``
        costing about 8 us (pyzmq builds the exception and its traceback), is not made at all.
        An EOB acknowledgement still drains the queue (a sender of many short bursts gets one per
        burst, and leaving them queued would fill the socket's receive queue).
        """
        if timeout_ms and not self._poller.poll(timeout_ms):
            return
        stats = self.stats
        recv = self.socket.recv
        while True:
            try:
                # _recv_parts(NOBLOCK), inlined: a credit frame is one part
                first = recv(_NOBLOCK, False)
                second = None
                if first.more:
                    second = recv(0, False)
                    if second.more:
                        self._refuse_rest(second)
                header = decode_parts(first, second)[0]
            except _Again:
                return
            except FrameError as exc:
                self._bad(str(exc))
                continue
            if header[0] != _CREDIT:
                self._bad(f"a sender got a {Kind(header[0]).name} frame")
                continue
            self.credit += header[4]
            stats.credits += 1
            if header[2] & _EOB:
                self.bursts_acked += 1
            if need and self.credit >= need and not header[2] & _EOB:
                return  # (after an EOB acknowledgement read on: many short bursts queue many of them)

    def wait_credit(self, timeout_s: float | None = None) -> int:
        """Block until the receiver has granted credit (lockstep); return the credit."""
        self._take_credit(0)
        if self.credit == 0:
            self._take_credit(-1 if timeout_s is None else max(0, int(timeout_s * 1000)))
        return self.credit

    def anchor_pacing(self, ticks: int) -> None:
        """Realtime: tick *ticks* is due now (the device clock was set: ``set_time_now``)."""
        self._pace_origin = (time.monotonic(), int(ticks))

    def _pace(self, ticks: int) -> None:
        now = time.monotonic()
        if self._pace_origin is None:
            self._pace_origin = (now, ticks)
            return
        wall0, ticks0 = self._pace_origin
        due = wall0 + (ticks - ticks0) / self._rate_hz
        if due > now:
            time.sleep(due - now)
        elif now - due > 0.1:
            self.stats.late_frames += 1

    def send(self, samples: np.ndarray, *, time_ticks: int | None = None, sob: bool = False, eob: bool = False,
             timeout_s: float | None = None, owned: bool = False) -> int:
        """Send *samples*; return how many were sent (fewer only on a lockstep timeout).

        Parameters
        ----------
        samples : ndarray
            complex64 (fc32) or int16 (n, 2) (sc16), C-contiguous.
        time_ticks : int, optional
            Time of the first sample; default continues from the last sample sent.
        sob, eob : bool
            Start / end of burst flags (on the first / last frame).
        timeout_s : float, optional
            Lockstep only: how long this call waits, in all, for credit or for room to queue a
            frame (the receiver's queue full, or no receiver attached: it has gone away); it then
            returns what it sent so far. None: wait forever, as a blocking send does (a sender
            whose receiver has gone for good then blocks until one connects).
        owned : bool
            The caller will not modify *samples* again: send without copying.

        Frames hold ``spp`` samples at most; those of ``inline_bytes`` or less are copied
        into one message part, larger ones go zero-copy (*samples* is copied first unless
        *owned*). In realtime, samples that cannot be queued are dropped and counted in
        ``stats.lost_samples``; they still count as sent (the radio moved on).
        """
        total = samples.shape[0]
        if time_ticks is not None:
            self.next_ticks = int(time_ticks)  # a deliberate time jump, not a loss
        if total == 0 and not (sob or eob):
            return 0
        inline_samps = self._inline_samps
        spp = self.spp
        if not owned and ((total if total < spp else spp) > inline_samps or not samples.flags.c_contiguous):
            samples = np.array(samples, copy=True, order="C")  # some of it goes zero-copy
        if self._realtime:
            return self._send_realtime(samples, total, sob, eob)
        send = self._send
        stats = self.stats
        fmt, sid, rate, freq = int(self.fmt), self.stream_id, self._rate_hz, self.center_freq_hz
        deadline = None
        sent = 0
        while True:
            count = total - sent
            if count > spp:
                count = spp
            if self.credit < count:
                self._take_credit(0, count)  # only touch the socket when the credit runs short
                while self.credit == 0:
                    if timeout_s is None:
                        self._take_credit(-1, count)
                        continue
                    if deadline is None:
                        deadline = time.monotonic() + timeout_s
                    remaining = int(max(0.0, deadline - time.monotonic()) * 1000)
                    if remaining == 0:
                        return sent
                    self._take_credit(remaining, count)
                if self.credit < count:
                    count = self.credit
            last = sent + count >= total
            # samples the caller dropped (the channel emulator's detached receiver) go out as GAP
            lost = self._pending_lost
            flags = (_SOB if sob and not sent else 0) | (_EOB if last and eob else 0) | (_GAP if lost else 0)
            chunk = samples if count == total else samples[sent:sent + count]
            try:
                # NOBLOCK: a DEALER with no peer (the receiver went away) blocks a plain send for ever
                if count <= inline_samps:
                    send(_PACK(MAGIC, VERSION_INLINE, _DATA, fmt, flags | _INLINE, sid, count, self._seq,
                               self.next_ticks, lost, rate, freq) + chunk.data, _NOBLOCK)
                else:
                    # refused only as a whole message, at its first part
                    send(_PACK(MAGIC, VERSION, _DATA, fmt, flags, sid, count, self._seq, self.next_ticks, lost, rate,
                               freq), _NOBLOCK_SNDMORE)
                    send(chunk, 0, False)  # zero-copy
            except _Again:
                # no room: the receiver's queue is full, or no receiver is attached; the frame is
                # tried again (credit kept) once there is room, until the deadline
                if deadline is None and timeout_s is not None:
                    deadline = time.monotonic() + timeout_s
                if not self._wait_writable(deadline):
                    return sent
                continue
            if flags & _EOB:
                self.bursts_sent += 1
                if self.bursts_sent - self.bursts_acked >= ACK_DRAIN_BURSTS:
                    self._take_credit(0)  # read the acknowledgements before they fill the queue
            if lost:
                self._pending_lost = 0  # reported: the receiver counts it once
            self.credit -= count
            self._seq += 1
            self.next_ticks += count
            stats.frames += 1
            stats.samples += count
            sent += count
            if last:
                return sent

    def _wait_writable(self, deadline: float | None) -> bool:
        """Wait until a frame can be queued (True) or *deadline* (monotonic; None: never) passes (False)."""
        if deadline is None:
            self.socket.poll(-1, zmq.POLLOUT)
            return True
        remaining = int(max(0.0, deadline - time.monotonic()) * 1000)
        if remaining == 0:
            return False
        self.socket.poll(remaining, zmq.POLLOUT)
        return True

    def _send_realtime(self, samples: np.ndarray, total: int, sob: bool, eob: bool) -> int:
        """Paced by the wall clock, never blocking: a frame that finds the queue full is dropped and counted."""
        send = self._send
        stats = self.stats
        fmt, sid, rate, freq = int(self.fmt), self.stream_id, self._rate_hz, self.center_freq_hz
        inline_samps, spp = self._inline_samps, self.spp
        poll = self._poller.poll
        owed = self._eob_owed
        sent = 0
        while True:
            count = min(spp, total - sent)
            last = sent + count >= total
            chunk = samples if count == total else samples[sent:sent + count]
            self._pace(self.next_ticks)
            if poll(0):  # a poll costs less than the zmq.Again of a read that finds nothing
                self._take_credit(0)  # unused, but never left unread (see the module docstring)
            if owed is not None:
                owed = self._send_owed_eob()  # the end of the last burst goes first
            lost = self._pending_lost
            flags = (_SOB if sob and not sent else 0) | (_EOB if last and eob else 0) | (_GAP if lost else 0)
            try:
                if owed is not None:
                    raise _Again  # still no room for it: this frame is dropped too, so the order holds
                if count <= inline_samps:
                    send(_PACK(MAGIC, VERSION_INLINE, _DATA, fmt, flags | _INLINE, sid, count, self._seq,
                               self.next_ticks, lost, rate, freq) + chunk.data, _NOBLOCK)
                else:
                    # refused only as a whole message, at its first part
                    send(_PACK(MAGIC, VERSION, _DATA, fmt, flags, sid, count, self._seq, self.next_ticks, lost, rate,
                               freq), _NOBLOCK_SNDMORE)
                    send(chunk, 0, False)  # zero-copy
                self.bursts_sent += bool(flags & _EOB)
                self._pending_lost = 0
                self._seq += 1
                stats.frames += 1
                stats.samples += count
            except _Again:
                self._pending_lost += count
                stats.lost_samples += count
                if flags & _EOB:
                    # the receiver must still learn the loss and see the end of the burst
                    owed = self._eob_owed = (self.next_ticks + count, self._pending_lost)
            self.next_ticks += count
            sent += count
            if last:
                return sent

    def _send_owed_eob(self) -> tuple[int, int] | None:
        """Try (without blocking) the empty ``GAP``+``EOB`` frame that ends a burst whose last frame was dropped.

        It carries every sample lost up to the end of that burst (two such bursts in a row share
        one). Returns what is still owed: None once it is sent.
        """
        ticks, lost = self._eob_owed
        flags = _EOB | (_GAP if lost else 0)
        head = (_DATA, int(self.fmt), flags, self.stream_id, 0, self._seq, ticks, lost, self._rate_hz,
                self.center_freq_hz)
        try:
            if self._inline_samps >= 0:
                self._send(_PACK(MAGIC, VERSION_INLINE, head[0], head[1], flags | _INLINE, *head[3:]), _NOBLOCK)
            else:  # a receiver from before wire version 2: two parts, the second empty
                self._send(_PACK(MAGIC, VERSION, *head), _NOBLOCK_SNDMORE)
                self._send(b"")
        except _Again:
            return self._eob_owed
        self._eob_owed = None
        self._pending_lost -= lost
        self._seq += 1
        self.bursts_sent += 1
        self.stats.frames += 1
        return None

    def _deliver_owed_eob(self, deadline: float) -> bool:
        """Retry the owed end of burst until it is sent (True) or *deadline* (monotonic) passes."""
        while self._send_owed_eob() is not None:
            remaining = int(max(0.0, deadline - time.monotonic()) * 1000)
            if remaining == 0:
                return False
            self._take_credit(0)  # keep the receiver's grants flowing while waiting
            self.socket.poll(min(remaining, _RETRY_GRANT_MS), zmq.POLLOUT)
        return True

    def wait_acknowledged(self, timeout_s: float) -> bool:
        """Wait up to *timeout_s* until the receiver has acknowledged every burst sent (EOB).

        In realtime, an end of burst still owed (its frame was dropped) is sent first: it is
        tried at least once, even with a *timeout_s* of 0.
        """
        deadline = time.monotonic() + timeout_s
        if self._eob_owed is not None and not self._deliver_owed_eob(deadline):
            return False
        while self.bursts_acked < self.bursts_sent:
            remaining = int(max(0.0, deadline - time.monotonic()) * 1000)
            if remaining == 0:
                return False
            self._take_credit(remaining)
        return True

    def close(self, linger_ms: int | None = None) -> None:
        """Wait (up to the linger time) for the last burst's acknowledgement, then close.

        In realtime, a loss not yet reported downstream is sent first, in an empty ``GAP`` +
        ``EOB`` frame (the stream ends here), retried up to the linger time (tried once with 0).
        """
        sock = getattr(self, "socket", None)
        linger = self.options.linger_ms if linger_ms is None else linger_ms
        is_open = sock is not None and not sock.closed
        if is_open and self._pending_lost and self._eob_owed is None:
            self._eob_owed = (self.next_ticks, self._pending_lost)
        if is_open and linger == 0 and self._eob_owed is not None:
            self._send_owed_eob()
        unacknowledged = is_open and (self.bursts_sent > self.bursts_acked or self._eob_owed is not None)
        if unacknowledged and linger != 0 and not self.wait_acknowledged(linger / 1000 if linger > 0 else 3600.0):
            log.warning("StreamSender %s: closing without the receiver's acknowledgement of the last burst", self.addr)
        if is_open and self._eob_owed is not None:
            log.warning("StreamSender %s: closing with %d dropped samples never reported to the receiver",
                        self.addr, self._pending_lost)
        super().close(linger_ms)


class StreamReceiver(_Socket):
    """Receives vusrp data frames (connects by default) and grants lockstep credit.

    Parameters
    ----------
    addr : str
        ZeroMQ endpoint.
    options : EndpointOptions
        Default: connect.
    window : int
        Samples the sender may have in flight (credit window).
    """

    def __init__(self, addr: str, options: EndpointOptions | None = None, *, window: int = DEFAULT_WINDOW,
                 context: zmq.Context | None = None) -> None:
        super().__init__(addr, options or EndpointOptions(bind=False), context)
        if window < 1:
            raise ConfigError(f"window={window} must be >= 1")
        self.window = int(window)
        self._grant_threshold = max(1, self.window // 2)
        self._to_grant = 0
        self._acks_owed = 0  # EOB acknowledgements that found the sender's queue full
        self._started = False
        self._rcvtimeo = -1  # the socket's ZMQ_RCVTIMEO, cached (setting it is a system call)
        self._last_seq: dict[int, int] = {}
        self.max_samps = self.options.max_samps
        # largest legal message part: header + max_samps fc32 samples (ZMQ_MAXMSGSIZE is per part)
        self._open(HEADER_SIZE + self.max_samps * sample_bytes(Format.FC32))
        # The socket's connection events (see _check_peers), read only between waits, never per frame.
        self._peers = 0  # senders attached (handshakes minus their disconnections)
        self._failed_handshakes = 0  # connections that never attached (each still ends in a disconnection)
        self._regrant = False  # a sender went: the next one to attach gets a fresh window
        try:
            self._monitor = self._open_monitor()
        except BaseException:
            super().close(0)
            raise

    def _open_monitor(self) -> zmq.Socket:
        """A PAIR socket that receives this socket's connection events (``_PEER_EVENTS``)."""
        addr = f"inproc://vusrp-receiver-events-{next(_MONITOR_IDS)}"
        self.socket.monitor(addr, _PEER_EVENTS)
        monitor = self.context.socket(zmq.PAIR)
        # unbounded: libzmq blocks the socket's I/O thread on a full event queue (read only between waits)
        monitor.rcvhwm = 0
        monitor.linger = 0
        try:
            monitor.connect(addr)
        except BaseException:
            monitor.close(0)
            raise
        return monitor

    def start(self) -> None:
        """Grant the first window of credit (idempotent)."""
        if not self._started:
            self._started = True
            self._grant(self.window)

    def _grant(self, count: int, flags: int = 0) -> bool:
        """Send *count* samples of credit (with *flags* on the first frame); False if the sender
        has no room, the credit and an EOB acknowledgement then being kept for later."""
        send = self._send
        while count > 0 or flags:
            step = count if count < 0xFFFFFFFF else 0xFFFFFFFF
            try:
                # encode_frame(FrameHeader(kind=Kind.CREDIT, flags=flags, num_samps=step)), packed directly
                send(_PACK(MAGIC, VERSION, _CREDIT, _CREDIT_FMT, flags, 0, step, 0, 0, 0, _CREDIT_RATE, 0.0), _NOBLOCK)
            except _Again:
                # No sender attached yet, or its queue is full: keep the credit (and the
                # acknowledgement) until it has room.
                self._to_grant += count
                if flags & _EOB:
                    self._acks_owed += 1
                return False
            count -= step
            flags = 0
        return True

    def _flush_grants(self) -> None:
        while self._acks_owed:
            self._acks_owed -= 1
            count, self._to_grant = self._to_grant, 0
            if not self._grant(count, _EOB):
                return
        if self._to_grant:
            count, self._to_grant = self._to_grant, 0
            self._grant(count)

    def _check_peers(self) -> None:
        """Read the socket's connection events: a sender that attaches after one went gets a fresh window.

        The credit a sender held when it went (and what it had in flight) is lost with it, and so
        are the EOB acknowledgements still owed to it; the receiver returns what it consumes, so
        without this the window granted to a dead sender would never be granted again and a
        restarted sender would wait for credit for ever. A grant still queued in the socket
        when the sender went (a connecting receiver keeps its queue across reconnections) goes
        to the next one: it then holds at most two windows, once. Several senders attached at
        once are not supported (a DEALER deals the credit round-robin between them).
        """
        monitor = self._monitor
        while monitor.poll(0):
            event = parse_monitor_message(monitor.recv_multipart())["event"]
            if event == zmq.EVENT_HANDSHAKE_SUCCEEDED:
                self._peers += 1
                if self._regrant:
                    self._regrant = False
                    self._fresh_window()
            elif event == zmq.EVENT_DISCONNECTED:
                if self._failed_handshakes:
                    self._failed_handshakes -= 1  # it never attached: nothing was granted to it
                    continue
                self._peers = max(0, self._peers - 1)
                log.info("StreamReceiver %s: the sender went; the next one gets a fresh window", self.addr)
                self._to_grant = 0
                self._acks_owed = 0
                self._last_seq.clear()  # the next sender numbers its own frames
                if self._peers:
                    self._fresh_window()  # another sender attached before this one's departure was read
                else:
                    self._regrant = True
            else:  # a handshake failed
                self._failed_handshakes += 1

    def _fresh_window(self) -> None:
        self._to_grant = 0
        self._acks_owed = 0
        if self._started:
            self._grant(self.window)  # kept for a retry when the sender's queue has no room yet

    def close(self, linger_ms: int | None = None) -> None:
        """Close at once by default: credit owed to a sender that has gone is worth nothing."""
        close_monitor(self.socket, getattr(self, "_monitor", None))
        super().close(0 if linger_ms is None else linger_ms)

    def discard(self) -> int:
        """Drop every frame queued now (returning their credit); return how many.

        A dropped frame that ends a burst is acknowledged as ``recv_frame`` would (the sender's
        ``close`` waits for that acknowledgement).
        """
        dropped = 0
        while True:
            try:
                first, second = self._recv_parts(_NOBLOCK)
                header, _ = decode_parts(first, second, self.max_samps)
            except _Again:
                if self._acks_owed:
                    self._flush_grants()  # now, not at the next recv_frame (there may be none)
                return dropped
            except FrameError as exc:
                self._bad(str(exc))
                continue
            if header.kind == _DATA:
                self._to_grant += header.num_samps
                dropped += 1
                if header.flags & _EOB:
                    self._acks_owed += 1

    def _wait_ms(self, deadline: float | None) -> int:
        """The receive timeout for the next wait: one of ``_WAIT_STEPS_MS`` up to *deadline* (None: 1 s)."""
        if self._acks_owed or self._to_grant >= self._grant_threshold or self._regrant:
            # a grant found no sender attached, or its queue full: retry it soon; or a sender
            # went: look for the next one soon (it waits for its window)
            limit = _RETRY_GRANT_MS
        elif deadline is None:
            return _WAIT_STEPS_MS[0]  # not for ever: the connection events are read between waits
        else:
            limit = 1 << 30
        if deadline is not None:
            limit = min(limit, int((deadline - time.monotonic()) * 1000))
        for step in _WAIT_STEPS_MS:
            if step <= limit:
                return step
        return 0

    def recv_frame(self, timeout_s: float | None = None) -> tuple[FrameHeader, np.ndarray] | None:
        """The next valid data frame, or None after *timeout_s* (None: wait forever).

        Malformed frames are counted in ``stats.bad_frames``, logged and skipped. The
        returned samples are aligned to the sample size and normally a zero-copy view of the
        message, a copy where libzmq delivered it misaligned (see ``wire.decode_frame``:
        read-only for a two-part frame, whose buffer over ``inproc`` is the sender's own);
        the credit for them is returned to the sender when the next frame is asked for.
        """
        if not self._started:
            self.start()
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        socket = self.socket
        recv = socket.recv
        # the usual case first: no grant pending and a wait of a second or more (or forever, a
        # second at a time: the connection events are read between waits)
        wait = _WAIT_STEPS_MS[0] if timeout_s is None or timeout_s >= 1.0 else None
        if self._regrant:
            wait = None
        while True:
            if self._acks_owed or self._to_grant >= self._grant_threshold:
                self._flush_grants()
                wait = None
            # Credit below the threshold stays here while waiting: the sender then still holds
            # 7/8 of the window minus what is in flight, so it is never starved by it, and a
            # credit message per frame (when the consumer keeps up) would cost both ends CPU.
            if wait is None:
                wait = self._wait_ms(deadline)
            if wait != self._rcvtimeo:
                socket.rcvtimeo = self._rcvtimeo = wait
            try:
                # a blocking receive with a timeout: cheaper than NOBLOCK + Again + poll per frame;
                # _recv_parts, inlined (this is the hot path)
                first = recv(0, False)
                second = None
                if first.more:
                    second = recv(0, False)
                    if second.more:
                        self._refuse_rest(second)
                header, samples = decode_parts(first, second, self.max_samps)
            except _Again:
                if self._monitor.poll(0):
                    self._check_peers()  # only when nothing came: a sender may have gone or come
                if wait == 0 and self._to_grant < self._grant_threshold and not self._acks_owed:
                    return None
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                wait = None
                continue
            except FrameError as exc:
                self._bad(str(exc))
                wait = None
                continue
            kind, _, flags, stream_id, num_samps, seq, _, lost_samps, _, _ = header
            if kind != _DATA:
                self._bad(f"a receiver got a {Kind(kind).name} frame")
                wait = None
                continue
            last = self._last_seq.get(stream_id)
            if last is not None and seq != last + 1:
                self.stats.out_of_sequence += 1
            self._last_seq[stream_id] = seq
            stats = self.stats
            stats.frames += 1
            stats.samples += num_samps
            if lost_samps:
                stats.lost_samples += lost_samps
            self._to_grant += num_samps
            if flags & _EOB:
                # acknowledge the end of the burst now, with all the credit owed (after any
                # acknowledgement still owed from a full queue)
                self._acks_owed += 1
                self._flush_grants()
            return header, samples
