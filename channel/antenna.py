"""Antenna gain patterns: isotropic, ideal half-wave dipole, and measured 3.4 GHz tables.

The measured tables come from anechoic-chamber files of the AERPAW sounder's antennas
(``SA-1400-5900`` on the vehicles, ``RM-WB1-DN-BLK``). The package ships a compact derived
table, ``channel/data/antenna_patterns.csv``: total gain (dBi) against the polar angle theta
from the antenna axis, 0..180 degrees in 3-degree steps, power-averaged over azimuth.
:func:`derive_pattern_table` rebuilds it from the chamber files (see ``channel/data/README.md``).

Axis convention (checked against the data): the chamber files sample theta in [-pi, pi] and phi
in [0, pi); a point (phi, -theta) is the same direction as (phi + pi, theta), so the polar angle
is ``|theta|``. The SA-1400 has its deepest null (about -20 dBi) at theta = 0 and a weaker one
(-12 dBi) at theta = 180; its maximum (about -5 dBi) lies near theta = 120-135.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from .errors import ConfigError, InputError

__all__ = ["PATTERNS", "PATTERN_TABLE", "derive_pattern_table", "pattern_gain_db", "pattern_table_columns"]

PATTERN_TABLE = Path(__file__).resolve().parent / "data" / "antenna_patterns.csv"
PATTERNS = ("isotropic", "dipole", "sa1400", "rmwb1")
_TABLE_COLUMNS = {"sa1400": "sa1400_dbi", "rmwb1": "rmwb1_dbi"}


@functools.lru_cache(maxsize=1)
def _table() -> dict[str, np.ndarray]:
    try:
        lines = [ln for ln in PATTERN_TABLE.read_text(encoding="utf-8").splitlines() if ln and not ln.startswith("#")]
    except OSError as exc:
        raise ConfigError(f"{PATTERN_TABLE}: antenna pattern table missing") from exc
    names = lines[0].split(",")
    values = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]], dtype=np.float64)
    return {name: values[:, i] for i, name in enumerate(names)}


def pattern_table_columns() -> dict[str, np.ndarray]:
    """The shipped pattern table: ``theta_deg`` (the polar-angle grid) and one gain column per pattern."""
    return dict(_table())


def pattern_gain_db(name: str, theta_deg) -> np.ndarray:
    """Gain (dBi) of pattern ``name`` at polar angles ``theta_deg`` from the antenna axis.

    ``dipole`` is the ideal half-wave dipole (2.15 dBi broadside, nulls on the axis, floored at
    -40 dBi); table patterns are interpolated linearly in dB.
    """
    theta = np.asarray(theta_deg, dtype=np.float64)
    if name == "isotropic":
        return np.zeros_like(theta)
    if name == "dipole":
        t = np.radians(theta)
        s = np.sin(t)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.cos(0.5 * np.pi * np.cos(t)) / s
        g = 1.64 * np.where(np.abs(s) < 1e-9, 0.0, f) ** 2
        return 10.0 * np.log10(np.maximum(g, 1e-4))
    if name in _TABLE_COLUMNS:
        tab = _table()
        return np.interp(np.clip(theta, 0.0, 180.0), tab["theta_deg"], tab[_TABLE_COLUMNS[name]])
    raise ConfigError(f"unknown antenna pattern {name!r} (known: {', '.join(PATTERNS)})")


def derive_pattern_table(path: str | Path, step_deg: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth-averaged total gain against polar angle from a chamber file.

    Parameters
    ----------
    path : path
        Tab-separated chamber export (3 header lines, then ``Phi Theta E-Total-dB ...``, radians).
    step_deg : float
        Output polar-angle step (0..180).

    Returns
    -------
    theta_deg, gain_dbi : numpy.ndarray
    """
    path = Path(path)
    try:
        data = np.loadtxt(path, skiprows=4, usecols=(0, 1, 2))
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read antenna pattern: {exc}") from exc
    if data.ndim != 2 or data.shape[1] != 3:
        raise InputError(f"{path}: expected columns Phi, Theta, E Total dB")
    polar = np.degrees(np.abs(data[:, 1]))
    lin = 10.0 ** (data[:, 2] / 10.0)
    theta_out = np.arange(0.0, 180.0 + step_deg / 2, step_deg)
    gain = np.empty_like(theta_out)
    for i, t in enumerate(theta_out):
        sel = np.abs(polar - t) < step_deg / 2
        gain[i] = 10.0 * np.log10(lin[sel].mean())
    return theta_out, gain
