"""argparse value types shared by the ``foxhunt`` commands.

An empty string given for a path or an address had meant "the current folder" (``type=Path``
makes ``""`` into ``.``) or "not given" (``if args.out:``), with exit 0 either way; these refuse
it, and argparse names the option (exit 2).
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["nonempty", "nonempty_path"]


def nonempty(text: str) -> str:
    """*text*, unless it is empty or blank."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def nonempty_path(text: str) -> Path:
    """*text* as a :class:`~pathlib.Path`, unless it is empty or blank."""
    return Path(nonempty(text))
