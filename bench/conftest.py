"""Fixtures of the sounder benchmarks: the shared, seeded inputs and the GNU Radio peer.

Run with ``python -m pytest bench/`` (pytest-benchmark). Every ratio test times both sides in the
same run, on the same input, best of several short runs (the machine is shared).
"""

from __future__ import annotations

import pytest

from sounder.benchmark import BenchInput, gr_available, make_input

__all__: list[str] = []

BENCH_SECONDS = 1.0  # of 2 MS/s input per timed run


@pytest.fixture(scope="session")
def bench_input() -> BenchInput:
    """1 s of the default waveform, +1.5 kHz carrier offset, Es/N0 = 20 dB (every receiver locks)."""
    return make_input(BENCH_SECONDS)


@pytest.fixture(scope="session")
def low_snr_input() -> BenchInput:
    """The same at Es/N0 = -15 dB (only the fast receiver locks; it then runs its early/late pass)."""
    return make_input(BENCH_SECONDS, esn0_db=-15.0)


@pytest.fixture(scope="session")
def gnuradio() -> None:
    """Skip unless Debian's GNU Radio can run the AERPAW flowgraph."""
    if not gr_available():
        pytest.skip("GNU Radio (Debian's /usr/bin/python3 with gnuradio) is not installed")
