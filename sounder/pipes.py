"""What a command line does when the reader of its stdout goes away (``foxhunt ... | head -1``).

The sounder's, the channel's and the radio commands share it (``channel`` and ``search`` may use
``sounder``).
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable

__all__ = ["quiet_on_closed_stdout", "stdout_gone"]


def stdout_gone() -> None:
    """Send the rest of stdout to /dev/null, so neither later prints nor the interpreter's final
    flush raise ``BrokenPipeError``; a stdout without a file descriptor (captured) is left as it is."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # stdout without a file descriptor: nothing to redirect
        pass


def quiet_on_closed_stdout(main: Callable[..., int]) -> Callable[..., int]:
    """Wrap a ``main(argv=None) -> int``: when the reader of stdout leaves (``... --json | head -c1``),
    end with status 0 and no traceback (:func:`stdout_gone`) instead of ``BrokenPipeError``."""

    @functools.wraps(main)
    def wrapped(*args, **kwargs) -> int:
        try:
            return main(*args, **kwargs)
        except BrokenPipeError:
            stdout_gone()
            return 0

    return wrapped
