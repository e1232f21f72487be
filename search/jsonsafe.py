"""JSON output without NaN or Infinity, which JSON does not have (``json.dumps`` would write bare
``NaN`` that strict parsers refuse): non-finite floats become ``null``."""

from __future__ import annotations

import math

__all__ = ["json_safe"]


def json_safe(obj: object) -> object:
    """*obj* with every non-finite float, at any depth of dicts, lists and tuples, replaced by None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj
