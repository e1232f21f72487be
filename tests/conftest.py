"""Shared pytest fixtures: seeded generators, free loopback ports, data paths; a derandomised
hypothesis profile."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import numpy as np
import pytest

__all__: list[str] = []

# Every hypothesis test draws the same examples on every run (seeded, like the rest of the suite),
# and no example database carries failures from one run into the next. Loaded here, before the
# test modules are imported, so their ``@settings(...)`` inherit it.
try:
    from hypothesis import settings as _hypothesis_settings
except ImportError:  # hypothesis is a test extra: the tests that use it import it themselves
    pass
else:
    _hypothesis_settings.register_profile("foxhunt", derandomize=True, database=None, print_blob=True)
    _hypothesis_settings.load_profile("foxhunt")

REPO = Path(__file__).resolve().parent.parent
# the shared reference data beside the checkout, or where FOXHUNT_SHARED_DATA says
SHARED_DATA = Path(os.environ.get("FOXHUNT_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh generator with a fixed seed: every test is reproducible bit for bit."""
    return np.random.default_rng(20231213)


@pytest.fixture
def free_port() -> int:
    """A currently free TCP port on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared reference data folder (real flights, field, antennas); skip if absent."""
    if not SHARED_DATA.exists():
        pytest.skip(f"shared data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture
def bench_targets():
    """``bench/targets.py`` as a module (it is a script, not part of a package)."""
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "bench" / "targets.py"
    spec = importlib.util.spec_from_file_location("bench_targets_for_tests", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
