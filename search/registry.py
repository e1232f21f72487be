"""Finding strategies: by name through the ``foxhunt.strategies`` entry-point group, or ``module:Class``.

A package (foxhunt itself or any other) registers strategies in its ``pyproject.toml``::

    [project.entry-points."foxhunt.strategies"]
    aerpaw = "search.strategies.aerpaw:AerpawStrategy"

and ``foxhunt mission --strategy aerpaw`` finds it. ``--strategy mypkg.mymod:MyStrategy`` loads a
class directly without registering it.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from .errors import StrategyError
from .strategy import Strategy

__all__ = ["ENTRY_POINT_GROUP", "DEFAULT_STRATEGY_ORDER", "list_strategies", "load_strategy", "default_strategy"]

ENTRY_POINT_GROUP = "foxhunt.strategies"

# plain `foxhunt mission` flies the first of these that is registered
DEFAULT_STRATEGY_ORDER = ("foxhunt", "aerpaw")


def list_strategies() -> dict[str, str]:
    """Registered strategy names -> ``module:Class`` targets, sorted by name."""
    return {ep.name: ep.value for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name)}


def default_strategy() -> str:
    """The name plain ``foxhunt mission`` uses: ``foxhunt`` if registered, else ``aerpaw``."""
    names = list_strategies()
    for name in DEFAULT_STRATEGY_ORDER:
        if name in names:
            return name
    raise StrategyError(f"no default strategy registered in the {ENTRY_POINT_GROUP!r} entry-point group "
                        f"(expected one of {', '.join(DEFAULT_STRATEGY_ORDER)}; is foxhunt installed?)")


def load_strategy(spec: str) -> type[Strategy]:
    """The strategy class for a registered name or a ``module:Class`` path.

    Raises
    ------
    search.errors.StrategyError
        Unknown name (the message lists the registered ones), unimportable module, missing class,
        or a class that is not a :class:`~search.strategy.Strategy`.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise StrategyError("strategy name must be a non-empty string")
    spec = spec.strip()
    if ":" in spec:
        module_name, _, class_name = spec.partition(":")
        try:
            module = importlib.import_module(module_name)
        except (ImportError, ValueError, TypeError) as exc:  # ValueError/TypeError: an empty or relative name
            raise StrategyError(f"strategy {spec!r}: cannot import module {module_name!r} ({exc})") from exc
        try:
            cls = getattr(module, class_name)
        except AttributeError as exc:
            raise StrategyError(f"strategy {spec!r}: module {module_name!r} has no {class_name!r}") from exc
    else:
        matches = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == spec]
        if not matches:
            known = ", ".join(list_strategies()) or "none"
            raise StrategyError(f"unknown strategy {spec!r} (registered: {known}; or give module:Class)")
        try:
            cls = matches[0].load()
        except Exception as exc:  # an entry point's import may fail in any way
            raise StrategyError(f"strategy {spec!r}: loading {matches[0].value!r} failed ({exc})") from exc
    if not (isinstance(cls, type) and issubclass(cls, Strategy)):
        raise StrategyError(f"strategy {spec!r}: {cls!r} is not a subclass of search.strategy.Strategy")
    return cls
