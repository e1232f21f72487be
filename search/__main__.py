"""``python -m search`` is the ``foxhunt`` command."""

import sys

from search.cli import main

__all__: list[str] = []

sys.exit(main())
