"""``python -m sounder tx|rx ...``: the sounder's command lines without the ``foxhunt`` wrapper."""

from __future__ import annotations

import sys
from collections.abc import Sequence

__all__ = ["main"]

USAGE = ("usage: python -m sounder {tx,rx} [--help] ...\n"
         "  tx  write the sounder waveform to a file\n"
         "  rx  measure a recording")


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch ``tx`` / ``rx`` to :mod:`sounder.cli`."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    from .cli import rx_main, tx_main

    commands = {"tx": tx_main, "rx": rx_main}
    if argv[0] not in commands:
        print(f"python -m sounder: unknown command {argv[0]!r}\n{USAGE}", file=sys.stderr)
        return 2
    return commands[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
