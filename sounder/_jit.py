"""The one place where foxhunt's numba flags are chosen.

Every ``@njit`` kernel in foxhunt (``sounder`` and ``channel``) is decorated with
``njit(**JIT)``, ``njit(**JIT_EXACT)``, ``njit(**JIT_CACHE_STABLE)`` or ``njit(**JIT_PARALLEL)``
from here, so the flags are set on purpose once.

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
* ``JIT_CACHE_STABLE`` (the fast receiver's kernels) keeps only ``{"reassoc", "arcp"}``, for
  reproducibility: with the full set, a kernel that calls other kernels gave different bits
  compiled in the running process and loaded from the on-disk cache, so the fast receiver's
  measurements in the first run after a cache clear differed from every later run's and a
  seed did not reproduce a run across that boundary. Measured on the fast receiver: it
  happens with ``{"contract"}`` alone, with ``{"reassoc", "nsz"}`` and with
  ``{"reassoc", "arcp", "nsz"}``, not with ``{"reassoc"}``, ``{"reassoc", "arcp"}`` or with
  fastmath off. Throughput in the same minutes: 394/388 MS/s with the full set, 482/348 with
  this one (within the machine's noise); fastmath off cost 10-22 % and 2.4x on the faithful
  receiver, whose kernels keep ``JIT`` (they agree across the cache boundary).
  ``tests/test_jit_cache_reproducible.py`` compares a compiling process with a cache-loading
  one for the fast receiver and the channel's IQ path.
* ``parallel`` is off by default: the machines this runs on have 2 cores and every
  pipeline stage already runs in its own process or thread; kernels that benefit from
  ``prange`` (batch correlation over many periods) opt in with ``JIT_PARALLEL``.
* ``error_model="numpy"``: division by zero gives inf/nan like numpy instead of raising,
  which keeps kernels branch-free and equal to their numpy references.
"""

from __future__ import annotations

__all__ = ["FASTMATH", "FASTMATH_CACHE_STABLE", "JIT", "JIT_CACHE_STABLE", "JIT_EXACT", "JIT_PARALLEL"]

FASTMATH: frozenset[str] = frozenset({"contract", "reassoc", "arcp", "nsz"})

JIT: dict = {"cache": True, "fastmath": set(FASTMATH), "error_model": "numpy", "nogil": True}

JIT_EXACT: dict = {**JIT, "fastmath": False}

FASTMATH_CACHE_STABLE: frozenset[str] = frozenset({"reassoc", "arcp"})

JIT_CACHE_STABLE: dict = {**JIT, "fastmath": set(FASTMATH_CACHE_STABLE)}

JIT_PARALLEL: dict = {**JIT, "parallel": True}
