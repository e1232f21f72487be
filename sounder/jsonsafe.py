"""Strict JSON values for the sounder's ``--json`` outputs (no NaN or infinity tokens)."""

from __future__ import annotations

import math

__all__ = ["finite_or_none"]


def finite_or_none(value):
    """*value* with every non-finite float (an unknown SNR, the log of zero, a CIR entry that
    overflowed float32) made None, at any depth (dicts, lists, tuples)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return value
