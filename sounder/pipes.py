"""What a command line does when the reader of its stdout goes away (``foxhunt ... | head -1``).

The sounder's, the channel's and the radio commands share it (``channel`` and ``search`` may use
``sounder``).
"""

from __future__ import annotations

import os
import sys

__all__ = ["stdout_gone"]


def stdout_gone() -> None:
    """Send the rest of stdout to /dev/null, so neither later prints nor the interpreter's final
    flush raise ``BrokenPipeError``; a stdout without a file descriptor (captured) is left as it is."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # stdout without a file descriptor: nothing to redirect
        pass
