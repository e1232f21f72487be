"""A seed reproduces a run bit for bit whether the numba kernels were compiled in the process or
loaded from the on-disk cache (``cache=True``).

With the full fastmath set on the fast receiver's kernels it did not: its measurements in the
first run after a cache clear differed from every later run's (``sounder/_jit.py`` says which
flags and what changed). Two processes share an empty ``NUMBA_CACHE_DIR``: the first compiles and writes it,
the second loads from it (checked: it reports cache hits and no compile). Both print a digest of
the fast receiver's measurements and of the channel's IQ output for the same seeds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

__all__: list[str] = []

SCRIPT = textwrap.dedent("""
    import hashlib, json
    import numpy as np
    from sounder import Receiver, Transmitter
    from sounder.config import SounderConfig
    from sounder import _kernels_fast as KF
    from channel import Link, Pose, load_profile
    from channel import _kernels_block as KB

    s = SounderConfig()
    tx, rx = Transmitter(s), Receiver(s, mode="fast")
    rng = np.random.default_rng(1)
    h = hashlib.sha256()
    for k in range(40):
        x = tx.generate(s.period_samples).astype(np.complex64)
        rot = np.exp(1j * (2 * np.pi * 1234.5 * np.arange(x.size) / s.sample_rate_hz + 0.3 * k))
        noise = rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size)
        for m in rx.process((0.01 * x * rot + 0.02 * noise).astype(np.complex64)):
            h.update(np.float64([m.power_db, m.quality_db]).tobytes())
    link = Link(load_profile("testbed"), Pose(0.0, 3.0, -4.0, 1.5), np.random.default_rng(2))
    x = (0.3 * rng.standard_normal(2 * 16384)).astype(np.float32).view(np.complex64)
    g = hashlib.sha256()
    for b in range(30):
        t = b * 16384 / 2e6
        g.update(link.apply_iq(x, Pose(t, 40.0 + b, 20.0, 30.0, yaw_deg=3.0 * b),
                               Pose(t + 16384 / 2e6, 41.0 + b, 20.0, 30.0, yaw_deg=3.0 * b + 3.0)).tobytes())
    hits = sum(sum(f.stats.cache_hits.values()) for f in (KF.period_kernel, KF.track_periods, KB.iq_apply_block))
    misses = sum(sum(f.stats.cache_misses.values()) for f in (KF.period_kernel, KF.track_periods, KB.iq_apply_block))
    print(json.dumps({"rx": h.hexdigest(), "iq": g.hexdigest(), "hits": hits, "misses": misses}))
""")


def _run(cache_dir: str) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.timeout(900)
def test_compiled_and_cache_loaded_kernels_give_the_same_bits(tmp_path) -> None:
    cold = _run(str(tmp_path))
    warm = _run(str(tmp_path))
    assert cold["misses"] > 0 and cold["hits"] == 0      # the first process compiled
    assert warm["hits"] > 0 and warm["misses"] == 0      # the second loaded every kernel from the cache
    assert warm["rx"] == cold["rx"]
    assert warm["iq"] == cold["iq"]
