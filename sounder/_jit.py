"""The one place where foxhunt's numba flags are chosen.

Every ``@njit`` kernel in foxhunt (``sounder`` and ``channel``) is decorated with
``njit(**JIT)`` or ``njit(**JIT_PARALLEL)`` from here, so the flags are set on purpose once.

Why these flags:

* ``cache=True`` so a second process (a second ``foxhunt rx``) pays no compile time.
* ``fastmath`` is a *chosen set*, not ``True``: we allow contraction (FMA), reassociation
  and reciprocal approximations, which change results by a few ulp, but we do **not**
  allow ``nnan``/``ninf``: a NaN in an IQ stream must propagate and be seen, not be
  optimised into garbage.
* ``JIT_EXACT`` turns fastmath off for kernels whose result decides a discrete choice by
  comparing floats (which grid cell or sounder period a time falls in): there a few-ulp
  difference from numpy moves a boundary sample into the next period (seen: a 40 dB gain
  error at a block that ends exactly on a period boundary), so they round exactly like numpy.
* ``parallel`` is off by default: the machines this runs on have 2 cores and every
  pipeline stage already runs in its own process or thread; kernels that benefit from
  ``prange`` (batch correlation over many periods) opt in with ``JIT_PARALLEL``.
* ``error_model="numpy"``: division by zero gives inf/nan like numpy instead of raising,
  which keeps kernels branch-free and equal to their numpy references.
"""

from __future__ import annotations

__all__ = ["FASTMATH", "JIT", "JIT_EXACT", "JIT_PARALLEL"]

FASTMATH: frozenset[str] = frozenset({"contract", "reassoc", "arcp", "nsz"})

JIT: dict = {"cache": True, "fastmath": set(FASTMATH), "error_model": "numpy", "nogil": True}

JIT_EXACT: dict = {**JIT, "fastmath": False}

JIT_PARALLEL: dict = {**JIT, "parallel": True}
