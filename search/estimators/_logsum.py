"""A lean ``logsumexp`` for the posterior's hot path.

scipy's version handles complex input, signs and array-API dispatch; on the (cells x levels)
grids updated every second its overhead dominated a mission's run time. This one is the
plain max-shifted form for finite-or-minus-infinity float arrays (checked against scipy's in
``tests/test_search_estimators.py``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["logsumexp"]


def logsumexp(a: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """``log(sum(exp(a), axis))`` computed without overflow."""
    a = np.asarray(a, dtype=np.float64)
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):   # all -inf: log(0) = -inf is the right answer
        s = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    if axis is None:
        return float(s.reshape(()))
    return np.squeeze(s, axis=axis)
