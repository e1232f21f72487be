"""Helpers for RX tests: an in-memory frame source (exact control over ticks, rates and flags),
and a thread that takes one burst from a streamer."""

from __future__ import annotations

import threading

import numpy as np

from vusrp import RXMetadata
from vusrp.wire import FrameHeader

__all__ = ["ListSource", "take_burst"]


class ListSource:
    """A frame source that hands out prepared frames, then times out."""

    def __init__(self, frames: list[tuple[FrameHeader, np.ndarray]]) -> None:
        self.frames = list(frames)

    def start(self) -> None:
        """Nothing to grant."""

    def discard(self) -> int:
        """Nothing is queued before the stream starts (the frames *are* the stream)."""
        return 0

    def close(self) -> None:
        """Nothing to release."""

    def recv_frame(self, timeout_s: float | None = None) -> tuple[FrameHeader, np.ndarray] | None:
        """The next frame, or None (a timeout) when there are no more."""
        return self.frames.pop(0) if self.frames else None


def take_burst(streamer, rate_hz: float, timeout_s: float = 5.0) -> tuple[threading.Thread, list]:
    """Start a thread that receives from *streamer* until an end of burst or a timeout; it fills the
    returned list with ``(tick of the first sample, samples)`` per ``recv``."""
    received: list[tuple[int, np.ndarray]] = []

    def take() -> None:
        md = RXMetadata()
        buf = np.zeros(8000, np.complex64)
        while True:
            n = streamer.recv(buf, md, timeout_s)
            if n:
                received.append((md.time_spec.to_ticks(rate_hz), buf[:n].copy()))
            if md.end_of_burst or n == 0:
                return

    thread = threading.Thread(target=take)
    thread.start()
    return thread, received
