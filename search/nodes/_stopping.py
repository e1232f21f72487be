"""Waiting in a node without deafening it to SIGTERM: sends and sleeps that give up once asked to stop.

A node's signal handler only sets a flag (``stopping``, a list appended to). A blocking
``socket.send`` at the high-water mark (its consumer missing or gone) resumes after the handler
and blocks again, and ``time.sleep`` resumes for its remaining time (PEP 475), so the flag is
never looked at. These helpers wait in short slices and look at the flag after each.
"""

from __future__ import annotations

import time
from collections.abc import Sized

import zmq

__all__ = ["POLL_S", "send_or_stop", "sleep_or_stop"]

POLL_S = 0.2  # how often a waiting node looks at its stopping flag


def send_or_stop(sock: zmq.Socket, msg: bytes, stopping: Sized, poll_s: float = POLL_S) -> bool:
    """Send *msg* on *sock*, waiting for room as long as it takes, unless the node is stopping.

    Parameters
    ----------
    sock : zmq.Socket
        A socket whose send may block (a PUSH at its high-water mark, or with no peer).
    msg : bytes
        One single-frame message.
    stopping : Sized
        The node's stopping flag: non-empty once a signal asked it to end.
    poll_s : float
        The longest wait between two looks at *stopping*.

    Returns
    -------
    bool
        True once sent; False (not sent) when *stopping* was set before there was room.
    """
    timeout_ms = max(1, int(poll_s * 1000))
    while not stopping:
        try:
            sock.send(msg, zmq.NOBLOCK)
            return True
        except zmq.Again:
            sock.poll(timeout_ms, zmq.POLLOUT)  # lossless still: wait for room, but not deafly
    return False


def sleep_or_stop(seconds: float, stopping: Sized, poll_s: float = POLL_S) -> bool:
    """Sleep *seconds* in slices of at most *poll_s*; return False early once *stopping* is set."""
    deadline = time.monotonic() + seconds
    while not stopping:
        left = deadline - time.monotonic()
        if left <= 0:
            return True
        time.sleep(min(left, poll_s))
    return False
