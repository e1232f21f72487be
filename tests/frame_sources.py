"""An in-memory frame source for ``RXStreamer`` tests: exact control over ticks, rates and flags."""

from __future__ import annotations

import numpy as np

from vusrp.wire import FrameHeader

__all__ = ["ListSource"]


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
