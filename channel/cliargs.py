"""argparse value types of the ``foxhunt channel`` commands.

``type=Path`` turns ``""`` into ``.``, the current folder: ``validate --plot ""`` had written its
plots there, ``serve --stats ""`` named "." as its file.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["nonempty_path"]


def nonempty_path(text: str) -> Path:
    """*text* as a :class:`~pathlib.Path`; an empty one is refused, and argparse names the option."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return Path(text)
