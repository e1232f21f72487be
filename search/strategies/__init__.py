"""Search strategies shipped with foxhunt (registered in the ``foxhunt.strategies`` entry points).

Import a strategy from its module (``search.strategies.aerpaw``); this package imports nothing so
that loading one strategy does not load the others' dependencies.
"""

__all__: list[str] = []
