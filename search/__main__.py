"""``python -m search`` is the ``foxhunt`` command."""

import sys

from search.cli import main

__all__: list[str] = []

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
