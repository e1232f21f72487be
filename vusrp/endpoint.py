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

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import zmq

from .errors import ConfigError, FrameError
from .security import CurveKeys, check_bind_address
from .wire import (FORMAT_NAMES, HEADER, HEADER_SIZE, MAGIC, VERSION, Flag, Format, FrameHeader, Kind, decode_frame,
                   encode_frame, sample_bytes)

__all__ = [
    "EndpointOptions",
    "EndpointStats",
    "StreamSender",
    "StreamReceiver",
    "DEFAULT_SPP",
    "DEFAULT_WINDOW",
    "DEFAULT_MAX_SAMPS",
]

log = logging.getLogger(__name__)

DEFAULT_SPP = 16384  # samples per data frame
DEFAULT_WINDOW = 1 << 22  # lockstep credit window in samples (32 MiB of fc32 in flight at most)
DEFAULT_MAX_SAMPS = 1 << 21  # largest frame a receiver accepts (ZMQ_MAXMSGSIZE follows from it)
_REALTIME_HWM = 8  # frames queued per direction before a realtime sender drops
_RETRY_GRANT_MS = 50  # how often a receiver retries a grant that found no sender attached
_PACK = HEADER.pack
_DATA, _SOB, _EOB, _GAP = int(Kind.DATA), int(Flag.SOB), int(Flag.EOB), int(Flag.GAP)
_RCVMORE, _SNDMORE, _NOBLOCK = zmq.RCVMORE, zmq.SNDMORE, zmq.NOBLOCK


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
        self._poller = zmq.Poller()
        self._poller.register(sock, zmq.POLLIN)

    def _recv_message(self, flags: int = 0) -> list:
        """One multipart message: the header part as bytes (cheap), later parts zero-copy.

        About 4x cheaper per message than ``recv_multipart(copy=False)``, which makes a
        ``zmq.Frame`` of the 56-byte header too.
        """
        sock = self.socket
        parts: list = [sock.recv(flags)]
        while sock.getsockopt(_RCVMORE):
            parts.append(sock.recv(copy=False))
        return parts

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
        Written into every header (change with ``rate_hz``/``center_freq_hz`` attributes).
    fmt : str
        ``fc32`` or ``sc16``.
    stream_id : int
        Written into every header.
    spp : int
        Samples per frame at most.
    """

    def __init__(self, addr: str, options: EndpointOptions | None = None, *, rate_hz: float = 1e6,
                 center_freq_hz: float = 0.0, fmt: str = "fc32", stream_id: int = 0, spp: int = DEFAULT_SPP,
                 context: zmq.Context | None = None) -> None:
        super().__init__(addr, options or EndpointOptions(bind=True), context)
        if fmt not in FORMAT_NAMES:
            raise ConfigError(f"fmt={fmt!r} must be fc32 or sc16")
        if not 1 <= spp <= self.options.max_samps:
            raise ConfigError(f"spp={spp} must be within [1, {self.options.max_samps}]")
        if not rate_hz > 0:
            raise ConfigError(f"rate_hz={rate_hz} must be > 0")
        self.fmt = FORMAT_NAMES[fmt]
        self.rate_hz = float(rate_hz)
        self.center_freq_hz = float(center_freq_hz)
        self.stream_id = int(stream_id)
        self.spp = int(spp)
        self.credit = 0
        self.next_ticks = 0
        self._seq = 0
        self._pending_lost = 0
        self._pace_origin: tuple[float, int] | None = None
        self.bursts_sent = 0  # frames sent with EOB
        self.bursts_acked = 0  # EOB acknowledgements received
        # A sender only ever receives 56-byte credit frames; the limit leaves room for the CURVE
        # handshake's commands, which libzmq also holds to ZMQ_MAXMSGSIZE.
        self._open(4096)

    @property
    def realtime(self) -> bool:
        return self.options.clock == "realtime"

    def _take_credit(self, timeout_ms: int) -> None:
        """Read credit frames; wait up to *timeout_ms* for the first one (0: just drain)."""
        wait = timeout_ms
        while True:
            if not self._poller.poll(wait):
                return
            wait = 0
            parts = self._recv_message()
            try:
                header, _ = decode_frame(parts)
            except FrameError as exc:
                self._bad(str(exc))
                continue
            if header.kind != Kind.CREDIT:
                self._bad(f"a sender got a {Kind(header.kind).name} frame")
                continue
            self.credit += header.num_samps
            self.stats.credits += 1
            if header.flags & _EOB:
                self.bursts_acked += 1

    def wait_credit(self, timeout_s: float | None = None) -> int:
        """Block until the receiver has granted credit (lockstep); return the credit."""
        self._take_credit(0)
        if self.credit == 0:
            self._take_credit(-1 if timeout_s is None else max(0, int(timeout_s * 1000)))
        return self.credit

    def _pace(self, ticks: int) -> None:
        now = time.monotonic()
        if self._pace_origin is None:
            self._pace_origin = (now, ticks)
            return
        wall0, ticks0 = self._pace_origin
        due = wall0 + (ticks - ticks0) / self.rate_hz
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
            complex64 (fc32) or int16 (n, 2) (sc16).
        time_ticks : int, optional
            Time of the first sample; default continues from the last sample sent.
        sob, eob : bool
            Start / end of burst flags (on the first / last frame).
        timeout_s : float, optional
            Lockstep only: how long to wait for credit (None: forever).
        owned : bool
            The caller will not modify *samples* again: send without copying.

        In realtime, samples that cannot be queued are dropped and counted in
        ``stats.lost_samples``; they still count as sent (the radio moved on).
        """
        if not owned:
            samples = np.array(samples, copy=True, order="C")
        if time_ticks is not None:
            self.next_ticks = int(time_ticks)  # a deliberate time jump, not a loss
        total = samples.shape[0]
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        realtime = self.realtime
        send = self.socket.send
        fmt, sid, rate, freq = int(self.fmt), self.stream_id, self.rate_hz, self.center_freq_hz
        if total == 0 and not (sob or eob):
            return 0
        sent = 0
        first = True
        while sent < total or first:
            want = min(self.spp, total - sent)
            if realtime:
                count = want
            else:
                if self.credit < want:
                    self._take_credit(0)  # only touch the socket when the credit runs short
                    while self.credit == 0:
                        remaining = -1 if deadline is None else int(max(0.0, deadline - time.monotonic()) * 1000)
                        if remaining == 0 and deadline is not None:
                            return sent
                        self._take_credit(remaining)
                count = min(want, self.credit)
            last = sent + count >= total
            flags = (_SOB if first and sob else 0) | (_EOB if last and eob else 0) | (_GAP if self._pending_lost else 0)
            head = _PACK(MAGIC, VERSION, _DATA, fmt, flags, sid, count, self._seq, self.next_ticks,
                         self._pending_lost, rate, freq)
            chunk = samples[sent:sent + count]
            if realtime:
                self._pace(self.next_ticks)
                self._take_credit(0)  # unused, but never left unread (see the module docstring)
                try:
                    send(head, _NOBLOCK | _SNDMORE)  # refused only as a whole message, at its first part
                    send(chunk, copy=False)
                    self.bursts_sent += bool(flags & _EOB)
                    self._pending_lost = 0
                    self._seq += 1
                    self.stats.frames += 1
                    self.stats.samples += count
                except zmq.Again:
                    self._pending_lost += count
                    self.stats.lost_samples += count
            else:
                send(head, _SNDMORE)
                send(chunk, copy=False)
                self.bursts_sent += bool(flags & _EOB)
                self.credit -= count
                self._seq += 1
                self.stats.frames += 1
                self.stats.samples += count
            self.next_ticks += count
            sent += count
            first = False
        return sent

    def wait_acknowledged(self, timeout_s: float) -> bool:
        """Wait up to *timeout_s* until the receiver has acknowledged every burst sent (EOB)."""
        deadline = time.monotonic() + timeout_s
        while self.bursts_acked < self.bursts_sent:
            remaining = int(max(0.0, deadline - time.monotonic()) * 1000)
            if remaining == 0:
                return False
            self._take_credit(remaining)
        return True

    def close(self, linger_ms: int | None = None) -> None:
        """Wait (up to the linger time) for the last burst's acknowledgement, then close."""
        sock = getattr(self, "socket", None)
        linger = self.options.linger_ms if linger_ms is None else linger_ms
        unacknowledged = sock is not None and not sock.closed and self.bursts_sent > self.bursts_acked
        if unacknowledged and linger != 0 and not self.wait_acknowledged(linger / 1000 if linger > 0 else 3600.0):
            log.warning("StreamSender %s: closing without the receiver's acknowledgement of the last burst", self.addr)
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
        self._grant_threshold = max(1, self.window // 8)
        self._to_grant = 0
        self._started = False
        self._rcvtimeo = -1  # the socket's ZMQ_RCVTIMEO, cached (setting it is a system call)
        self._last_seq: dict[int, int] = {}
        self.max_samps = self.options.max_samps
        # largest legal message: header + max_samps fc32 samples
        self._open(HEADER_SIZE + self.max_samps * sample_bytes(Format.FC32))

    def start(self) -> None:
        """Grant the first window of credit (idempotent)."""
        if not self._started:
            self._started = True
            self._grant(self.window)

    def _grant(self, count: int, flags: int = 0) -> None:
        while count > 0 or flags:
            step = min(count, 0xFFFFFFFF)
            header = FrameHeader(kind=Kind.CREDIT, flags=flags, num_samps=step)
            try:
                self.socket.send_multipart(encode_frame(header), flags=zmq.NOBLOCK)
            except zmq.Again:
                # No sender attached yet: keep the credit until one is.
                self._to_grant += count
                return
            count -= step
            flags = 0

    def _flush_grants(self) -> None:
        if self._to_grant:
            count, self._to_grant = self._to_grant, 0
            self._grant(count)

    def close(self, linger_ms: int | None = None) -> None:
        """Close at once by default: credit owed to a sender that has gone is worth nothing."""
        super().close(0 if linger_ms is None else linger_ms)

    def discard(self) -> int:
        """Drop every frame queued now (returning their credit); return how many."""
        dropped = 0
        while self._poller.poll(0):
            parts = self._recv_message()
            try:
                header, _ = decode_frame(parts, self.max_samps)
            except FrameError as exc:
                self._bad(str(exc))
                continue
            if header.kind == Kind.DATA:
                self._to_grant += header.num_samps
                dropped += 1
        return dropped

    def recv_frame(self, timeout_s: float | None = None) -> tuple[FrameHeader, np.ndarray] | None:
        """The next valid data frame, or None after *timeout_s* (None: wait forever).

        Malformed frames are counted in ``stats.bad_frames``, logged and skipped. The
        returned samples are a read-only view; the credit for them is returned to the
        sender when the next frame is asked for.
        """
        self.start()
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        recv = self._recv_message
        while True:
            if self._to_grant >= self._grant_threshold:
                self._flush_grants()
            # Credit below the threshold stays here while waiting: the sender then still holds
            # 7/8 of the window minus what is in flight, so it is never starved by it, and a
            # credit message per frame (when the consumer keeps up) would cost both ends CPU.
            remaining = -1 if deadline is None else int(max(0.0, deadline - time.monotonic()) * 1000)
            wait = remaining
            if self._to_grant >= self._grant_threshold:
                wait = _RETRY_GRANT_MS if remaining < 0 else min(remaining, _RETRY_GRANT_MS)  # no peer yet
            if wait != self._rcvtimeo:
                self.socket.rcvtimeo = self._rcvtimeo = wait
            try:
                # a blocking receive with a timeout: cheaper than NOBLOCK + Again + poll per frame
                parts = recv()
            except zmq.Again:
                if wait != remaining:
                    continue
                return None
            try:
                header, samples = decode_frame(parts, self.max_samps)
            except FrameError as exc:
                self._bad(str(exc))
                continue
            if header.kind != Kind.DATA:
                self._bad(f"a receiver got a {Kind(header.kind).name} frame")
                continue
            last = self._last_seq.get(header.stream_id)
            if last is not None and header.seq != last + 1:
                self.stats.out_of_sequence += 1
            self._last_seq[header.stream_id] = header.seq
            self.stats.frames += 1
            self.stats.samples += header.num_samps
            self.stats.lost_samples += header.lost_samps
            self._to_grant += header.num_samps
            if header.flags & _EOB:
                # acknowledge the end of the burst now, with all the credit owed
                count, self._to_grant = self._to_grant, 0
                self._grant(count, _EOB)
            return header, samples
