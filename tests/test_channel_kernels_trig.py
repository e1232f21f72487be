"""channel/_kernels_trig.py (the vectorisable sine and cosine) against numpy: random, edge and long arguments."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from channel._kernels_trig import MAX_ARGUMENT, cos, sincos
from sounder._jit import JIT


@njit(**JIT)
def _many(x, s, c, c2):
    # called from a fastmath loop, as the channel's kernels do (the reduction must survive it)
    for i in range(x.size):
        s[i], c[i] = sincos(x[i])
        c2[i] = cos(x[i])


def _run(x):
    s, c, c2 = np.empty_like(x), np.empty_like(x), np.empty_like(x)
    _many(x, s, c, c2)
    return s, c, c2


@pytest.mark.parametrize("scale", [1.0, 10.0, 1e3, 1e6, MAX_ARGUMENT])
def test_sincos_equals_numpy_random(rng, scale):
    """Within 4e-16 absolute (libm itself is within half an ulp) up to 1e3 rad; beyond, within
    4 ulp of the argument (which is all the precision a computed argument has)."""
    x = rng.uniform(-scale, scale, 50_000)
    s, c, c2 = _run(x)
    tol = max(4e-16, 4 * np.spacing(scale))
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=tol)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=tol)
    np.testing.assert_array_equal(c2, c)


def test_sincos_edges():
    """Quadrant boundaries (multiples of pi/4 and pi/2 and their neighbours), zero, tiny and
    denormal arguments, and NaN, inf and arguments beyond MAX_ARGUMENT giving NaN (seen, not hidden)."""
    k = np.arange(-400, 401)
    quarter = k * (np.pi / 4)
    x = np.concatenate([quarter, np.nextafter(quarter, np.inf), np.nextafter(quarter, -np.inf),
                        [0.0, -0.0, 1e-300, -1e-300, 5e-324, 1e-8, np.pi / 4 * (1 + 1e-15)]])
    s, c, _ = _run(x)
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=4e-16)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=4e-16)
    assert s[np.flatnonzero(x == 0.0)[0]] == 0.0 and c[np.flatnonzero(x == 0.0)[0]] == 1.0
    s, c, _ = _run(np.array([np.nan, np.inf, -np.inf, 2 * MAX_ARGUMENT]))
    assert np.isnan(s).all() and np.isnan(c).all()


def test_sincos_pythagoras_and_symmetry(rng):
    """sin^2 + cos^2 = 1 and the odd/even symmetries, to rounding."""
    x = rng.uniform(-1e4, 1e4, 20_000)
    s, c, _ = _run(x)
    sn, cn, _ = _run(-x)
    np.testing.assert_allclose(s * s + c * c, 1.0, atol=1e-15)
    np.testing.assert_array_equal(sn, -s)
    np.testing.assert_array_equal(cn, c)
