"""Finding the real external peers of the interop tests: Debian's GNU Radio and UHD.

GNU Radio is used as a *separate process* (Debian's ``/usr/bin/python3`` with its
``gnuradio`` package), never imported into foxhunt's interpreter: that keeps foxhunt
GNU Radio-free and lets each side use its own numpy.

When a peer is missing the test is skipped with the reason, unless the environment sets
``FOXHUNT_REQUIRE_PEERS=1`` (``.ci/run`` does): then the missing peer is a failure.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

__all__ = [
    "GR_PYTHON",
    "REQUIRE_PEERS",
    "gr_available",
    "need_gnuradio",
    "need_uhd",
    "run_gr",
    "uhd_available",
]

GR_PYTHON = os.environ.get("FOXHUNT_GR_PYTHON", "/usr/bin/python3")
REQUIRE_PEERS = os.environ.get("FOXHUNT_REQUIRE_PEERS", "") not in ("", "0")


@functools.cache
def gr_available() -> tuple[bool, str]:
    """(available, reason) for GNU Radio in ``GR_PYTHON``."""
    if not Path(GR_PYTHON).exists():
        return False, f"{GR_PYTHON} not found (install Debian's gnuradio)"
    proc = subprocess.run(
        [GR_PYTHON, "-c", "from gnuradio import gr, blocks, digital, filter, zeromq; print(gr.version())"],
        capture_output=True, text=True, timeout=120,
    )
    if proc.returncode != 0:
        return False, f"GNU Radio not importable by {GR_PYTHON}: {proc.stderr.strip()[-300:]}"
    return True, proc.stdout.strip()


@functools.cache
def uhd_available() -> tuple[bool, str]:
    """(available, reason) for the real ``uhd`` module in this interpreter."""
    try:
        import uhd  # noqa: F401
    except Exception as exc:  # ImportError or a broken binary module
        return False, f"uhd python module not importable here ({exc}); install python3-uhd"
    return True, "uhd"


def _need(check, what: str):
    ok, reason = check()
    if ok:
        return
    if REQUIRE_PEERS:
        pytest.fail(f"{what} is required (FOXHUNT_REQUIRE_PEERS=1) but missing: {reason}")
    pytest.skip(f"{what} missing: {reason}")


def need_gnuradio() -> None:
    """Skip (or fail under FOXHUNT_REQUIRE_PEERS) unless GNU Radio is available."""
    _need(gr_available, "GNU Radio")


def need_uhd() -> None:
    """Skip (or fail under FOXHUNT_REQUIRE_PEERS) unless the uhd module is importable."""
    _need(uhd_available, "UHD")


def run_gr(script: str, *args: str, timeout: float = 120.0, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run a GNU Radio Python *script* (source text) in Debian's python; raise on failure."""
    need_gnuradio()
    proc = subprocess.run(
        [GR_PYTHON, "-c", textwrap.dedent(script), *args],
        capture_output=True, text=True, timeout=timeout, cwd=cwd,
        env={k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")},
    )
    if proc.returncode != 0:
        raise AssertionError(f"GNU Radio script failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


PYTHON = sys.executable
