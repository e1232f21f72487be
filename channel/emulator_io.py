"""The channel emulator's stream ends: one buffered input per transmitter, one output per receiver.

``TxInput`` wraps a vusrp ``StreamReceiver`` (it connects to the transmitter's bound
address) and keeps the received samples on the transmitter's own timeline (the frames'
``time_ticks``): a forward time jump without loss is silence; a loss is silence *and* counted:
with ``GAP``, the header's ``lost_samps`` (at most the jump; the rest of the jump is silence),
after a sequence jump the whole time jump (the frames lost in between said nothing). Silence
is not stored (``take`` gives zeros where no samples are held, so a jump to UNIX time costs
nothing) and ``next_sample_tick`` tells the emulator where the next real sample is, so it can
jump over a long silence (``channel.emulator``). A step back in time is a new transmitter
process: its samples before the tick already buffered are dropped and counted as
``skipped_samples`` (they were received, not lost upstream), and so are samples that arrive
behind the emulator (at ticks it has already processed: a burst after an end of burst the
emulator did not wait for, a transmitter whose clock is behind the others), so ``samples +
skipped_samples`` is every sample received.

``RxOutput`` wraps a vusrp ``StreamSender`` (it binds the address the receiver connects to).
In lockstep a receiver that grants no credit for ``timeout_s`` is *detached*: its samples are
dropped and counted, so a dead receiver never stops the transmitters; when it grants credit
again the next frame carries ``GAP`` with the exact number of samples it missed. The wait for
credit is cut into ``_WAIT_SLICE_S`` slices, each followed by a look at the emulator's stop
request, so SIGTERM does not wait out ``timeout_s``.
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import zmq

from vusrp.endpoint import EndpointOptions, StreamReceiver, StreamSender

from .errors import InputError
from vusrp.frontend import fc32_from_sc16
from vusrp.wire import Flag, Format

__all__ = ["TxInput", "RxOutput", "TxInputStats", "RxOutputStats"]

log = logging.getLogger(__name__)

_WAIT_SLICE_S = 0.1  # lockstep: the longest wait for a receiver's credit between looks at a stop request


@dataclass
class TxInputStats:
    """Counters of one transmitter input (samples are exact)."""

    frames: int = 0
    samples: int = 0
    lost_samples: int = 0  # announced by the transmitter (GAP) or inferred from a sequence jump
    silence_samples: int = 0  # time jumps without loss (not stored: read back as zeros)
    resyncs: int = 0  # time went backwards: a new transmitter process
    skipped_samples: int = 0  # received at ticks already buffered (time went backwards) or processed, dropped
    late_frames: int = 0  # frames (partly) behind the ticks the emulator had processed: their samples are skipped
    rate_mismatch: int = 0  # frames at another rate than the emulator's, dropped


class TxInput:
    """Samples from one transmitter, addressable by tick."""

    def __init__(self, name: str, addr: str, options: EndpointOptions, rate_hz: float, window: int) -> None:
        self.name = name
        self.addr = addr
        self.rate_hz = float(rate_hz)
        self.receiver = StreamReceiver(addr, options, window=window)
        self.receiver.start()
        self.stats = TxInputStats()
        self._chunks: collections.deque[tuple[int, np.ndarray]] = collections.deque()
        self.first_tick: int | None = None
        self.end_tick: int | None = None  # tick after the last buffered sample
        self.ended = False  # EOB seen
        self.center_freq_hz: float | None = None
        self._last_seq: int | None = None
        self.consumed_tick: int | None = None  # everything before it has been taken

    @property
    def socket(self):
        return self.receiver.socket

    def buffered(self) -> int:
        """Ticks received and not taken yet (silence included: how far ahead this input is)."""
        if self.end_tick is None:
            return 0
        return self.end_tick - (self.consumed_tick if self.consumed_tick is not None else self.first_tick)

    def poll(self, max_buffered: int) -> int:
        """Take the frames queued now while fewer than *max_buffered* samples are held.

        The vusrp receiver returns a frame's credit when the next one is asked for, so not
        asking while the buffer is full is what bounds the transmitter (lockstep) and memory.
        """
        taken = 0
        while self.buffered() < max_buffered:
            got = self.receiver.recv_frame(0.0)
            if got is None:
                return taken
            header, raw = got
            taken += 1
            if header.rate_hz != self.rate_hz:
                self.stats.rate_mismatch += 1
                log.warning("TX %s: frame at %g Hz, the emulator runs at %g Hz; dropped", self.name,
                            header.rate_hz, self.rate_hz)
                continue
            x = fc32_from_sc16(raw) if header.fmt == Format.SC16 else np.array(raw, dtype=np.complex64)
            seq_jump = self._last_seq is not None and header.seq != self._last_seq + 1
            self._last_seq = header.seq
            tick = header.time_ticks
            self.center_freq_hz = header.center_freq_hz
            if self.end_tick is None:
                self.first_tick = tick
                if header.flags & Flag.GAP and header.lost_samps:
                    # the transmitter's clock ran before this input was connected: what it could
                    # not send is counted here (the stream starts at this frame), never silently
                    self.stats.lost_samples += header.lost_samps
                    log.warning("TX %s: %d samples lost upstream before its first frame (tick %d)", self.name,
                                header.lost_samps, tick)
            elif tick > self.end_tick:
                jump = tick - self.end_tick
                # GAP: the sender counted its loss (docs/wire.md); a longer jump is silence besides.
                # A sequence jump without GAP: frames lost in between, each sample of the jump may be one.
                lost = jump if seq_jump else min(header.lost_samps, jump) if header.flags & Flag.GAP else 0
                self.stats.lost_samples += lost
                self.stats.silence_samples += jump - lost
                if lost:
                    log.warning("TX %s: %d samples lost upstream before tick %d", self.name, lost, tick)
                # not stored: take() reads zeros where no chunk is (a jump may be 1.7e9 s long)
            elif tick < self.end_tick:
                skip = self.end_tick - tick
                self.stats.skipped_samples += min(skip, x.size)  # never dropped uncounted
                if skip >= x.size:
                    self.stats.resyncs += 1
                    log.warning("TX %s: time went back to tick %d (a restarted transmitter?); skipping "
                                "%d samples (%d so far)", self.name, tick, x.size, self.stats.skipped_samples)
                    continue
                x, tick = x[skip:], self.end_tick
            if self.consumed_tick is not None and tick < self.consumed_tick and x.size:
                x, tick = self._skip_late(x, tick, self.consumed_tick)
            if header.flags & Flag.SOB:
                self.ended = False
            if header.flags & Flag.EOB:
                self.ended = True
            self.stats.frames += 1
            self.stats.samples += x.size
            if x.size:
                self._chunks.append((tick, x))
            self.end_tick = tick + x.size

    def _skip_late(self, x: np.ndarray, tick: int, passed_tick: int) -> tuple[np.ndarray, int]:
        """Drop (and count) the samples of *x*, at *tick*, before *passed_tick*, which the emulator has processed."""
        late = min(passed_tick - tick, x.size)
        self.stats.skipped_samples += late
        self.stats.late_frames += 1
        n = self.stats.late_frames
        if n & (n - 1) == 0:  # 1, 2, 4, ...: a transmitter that stays behind logs a few lines
            log.warning("TX %s: %d samples at tick %d arrived after the emulator passed tick %d; skipped "
                        "(%d samples in %d late frames so far)", self.name, late, tick, passed_tick,
                        self.stats.skipped_samples, n)
        return x[late:], tick + late

    def _drop_before(self, t0: int) -> None:
        """Forget the held samples before *t0*, counted as skipped (sent before the emulator's first block)."""
        chunks = self._chunks
        while chunks and chunks[0][0] < t0:
            tick, x = chunks[0]
            chunks.popleft()
            kept_x, kept_tick = self._skip_late(x, tick, t0)
            if kept_x.size:
                chunks.appendleft((kept_tick, kept_x))
                break

    def next_sample_tick(self, t0: int) -> int | None:
        """The first tick at or after *t0* holding a received sample; None when none is held."""
        for tick, x in self._chunks:  # in tick order; take() has dropped those before its last block
            if tick + x.size > t0:
                return max(tick, t0)
        return None

    def skip_to(self, tick: int, from_tick: int) -> None:
        """Move the emulator from *from_tick* past silence to *tick*: held samples before
        *from_tick* (sent before the emulator's first block) are dropped as ``take`` would; one
        in ``[from_tick, tick)`` is an InputError (the emulator found silence there)."""
        nxt = self.next_sample_tick(from_tick)
        if nxt is not None and nxt < tick:
            raise InputError(f"TX {self.name}: cannot skip to tick {tick}, a sample is held at tick {nxt}")
        self._drop_before(from_tick)  # counted: held samples before the emulator's first block
        while self._chunks and self._chunks[0][0] + self._chunks[0][1].size <= tick:
            self._chunks.popleft()  # none holds a sample in [from_tick, tick) (checked above)
        self.consumed_tick = tick

    def take(self, t0: int, n: int) -> np.ndarray:
        """Samples ``[t0, t0 + n)`` (zeros where there are none); forgets everything before ``t0 + n``."""
        out = np.zeros(n, np.complex64)
        t1 = t0 + n
        if self._chunks and self._chunks[0][0] < t0:
            self._drop_before(t0)  # held from before the emulator's first block (poll skips later ones)
        self.consumed_tick = t1
        while self._chunks:
            tick, x = self._chunks[0]
            end = tick + x.size
            lo, hi = max(tick, t0), min(end, t1)
            if hi > lo:
                out[lo - t0:hi - t0] = x[lo - tick:hi - tick]
            if end <= t1:
                self._chunks.popleft()
            else:
                if tick < t1:
                    self._chunks[0] = (t1, x[t1 - tick:])
                break
        return out

    def close(self) -> None:
        self.receiver.close(0)


@dataclass
class RxOutputStats:
    """Counters of one receiver output (samples are exact)."""

    frames: int = 0  # frames sent (an empty GAP + EOB frame that ends a realtime burst included)
    samples: int = 0
    dropped_samples: int = 0  # lockstep: while the receiver granted no credit or at a stop; realtime: at the HWM
    detaches: int = 0


class RxOutput:
    """The summed channel output towards one receiver.

    Parameters
    ----------
    stop_requested : callable, optional
        Returns True once the emulator is stopping (SIGTERM): a lockstep send waiting for credit
        then gives up within ``_WAIT_SLICE_S``, the samples it did not send counted as dropped.
    """

    def __init__(self, name: str, addr: str, options: EndpointOptions, rate_hz: float, spp: int,
                 timeout_s: float, stop_requested: Callable[[], bool] | None = None) -> None:
        self.name = name
        self.addr = addr
        self.timeout_s = float(timeout_s)
        self.stop_requested = stop_requested or (lambda: False)
        self.sender = StreamSender(addr, options, rate_hz=rate_hz, spp=spp)
        # A DEALER with no peer blocks in send: bound it, so a dead receiver cannot stop the emulator.
        self.sender.socket.sndtimeo = max(1, int(self.timeout_s * 1000))
        self.stats = RxOutputStats()
        self.detached = False
        self._missed = 0
        self._credits_at_detach = 0

    def send(self, y: np.ndarray, t0: int, center_freq_hz: float, *, eob: bool = False) -> None:
        """Send one block at tick *t0*; never blocks longer than ``timeout_s``."""
        s = self.sender
        s.center_freq_hz = center_freq_hz
        frames_before = s.stats.frames
        try:
            self._send(y, t0, eob)
        finally:
            self.stats.frames += s.stats.frames - frames_before

    def _send(self, y: np.ndarray, t0: int, eob: bool) -> None:
        s = self.sender
        if s.realtime:
            before = s.stats.lost_samples
            s.send(y, time_ticks=t0, eob=eob, owned=True)
            self.stats.dropped_samples += s.stats.lost_samples - before
            self.stats.samples += y.size
            return
        if self.detached:
            s.wait_credit(0.0)
            if s.stats.credits == self._credits_at_detach:  # no new grant: nobody is taking samples
                self._missed += y.size
                self.stats.dropped_samples += y.size
                return
            log.warning("RX %s: attached again after %d dropped samples", self.name, self._missed)
            # the next frame carries GAP with the exact count (vusrp keeps it as _pending_lost)
            s._pending_lost += self._missed
            self._missed = 0
            self.detached = False
        sent = 0
        deadline = time.monotonic() + self.timeout_s
        while True:
            # in slices: a stop request is looked at between them (the frames are those of one call)
            wait_s = min(_WAIT_SLICE_S, max(0.0, deadline - time.monotonic()))
            try:
                sent += s.send(y[sent:], time_ticks=t0 + sent, eob=eob, owned=True, timeout_s=wait_s)
            except zmq.Again:  # credit left over from a receiver that is gone, and no peer to take it
                s.credit = 0
                break
            if sent == y.size or time.monotonic() >= deadline:
                break
            if self.stop_requested():
                self.stats.samples += sent
                self.stats.dropped_samples += y.size - sent  # the emulator stops: not a detach
                return
        self.stats.samples += sent
        if sent < y.size:
            self.detached = True
            s.wait_credit(0.0)  # drain grants already queued (a dead receiver's last ones)
            self._credits_at_detach = s.stats.credits
            s.credit = 0  # what is left was granted by a receiver that stopped taking samples
            self.stats.detaches += 1
            self._missed = y.size - sent
            self.stats.dropped_samples += self._missed
            log.warning("RX %s: no credit for %.1f s; detached (its samples are dropped and counted)", self.name,
                        self.timeout_s)

    def close(self) -> None:
        self.sender.close(200)
