"""Readers for recorded flights: the shared CSV format, MPACT-Lab AFAR ``.mat`` and AERPAW logs.

Every reader returns a :class:`FlightLog`: one row per sounder measurement with the vehicle
state interpolated to it, plus the true rover position when a JSON sidecar gives it. Times
are seconds since the first row, so a deadline of 180 s means "180 s after the log starts".

AERPAW logs are read as the testbed writes them: the radio logs are ``od`` output stamped with
the local wall-clock time, the vehicle log is either a CSV or the rover search script's own
text log (see :func:`read_aerpaw_logs`).
"""

from __future__ import annotations

import csv
import math
from datetime import tzinfo
from pathlib import Path

import numpy as np

from search.errors import InputError
from search.flightlog import _COLUMNS, FlightLog, VehicleTrack, _with_truth, read_sidecar
from search.flightlogs_aerpaw import read_aerpaw_logs
from search.flightlogs_mat import read_flight_mat

__all__ = [
    "FlightLog",
    "VehicleTrack",
    "read_flight",
    "read_flight_csv",
    "read_flight_mat",
    "read_aerpaw_logs",
    "read_sidecar",
]


def read_flight_csv(path: str | Path) -> FlightLog:
    """Read a flight in the shared CSV format (header row, one row per measurement) and its sidecar.

    Parameters
    ----------
    path : str or Path
        The CSV file (UTF-8, with or without a byte-order mark); ``F.json`` beside ``F.csv`` is
        read as the sidecar.

    Returns
    -------
    FlightLog

    Raises
    ------
    search.errors.InputError
        The file cannot be read, lacks a required column, has a row whose field count differs
        from the header's, a value that is not a finite number, or ``t_s`` going back in time;
        the message names ``path:line`` and the column. A bad sidecar (see :func:`_with_truth`).
    """
    path = Path(path)
    try:
        # utf-8-sig: a spreadsheet's byte-order mark would glue itself to the first column name
        with path.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            idx = {name: i for i, name in enumerate(h.strip() for h in header)}
            missing = [c for c in ("t_s", "lat_deg", "lon_deg", "alt_m", "power_db", "quality_db") if c not in idx]
            if missing:
                raise InputError(f"{path}: missing columns {missing}")
            rows, lines = [], []
            for r in reader:
                if r:
                    rows.append(r)
                    lines.append(reader.line_num)
    except (OSError, StopIteration, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path}: cannot read flight CSV ({exc})") from exc
    if not rows:
        raise InputError(f"{path}: no data rows after the header")
    # a row with more or fewer fields than the header is shifted or truncated: its values are not
    # the columns the header names
    for r, line in zip(rows, lines):
        if len(r) != len(header):
            raise InputError(f"{path}:{line}: row has {len(r)} fields, header has {len(header)}")
    cols: dict[str, np.ndarray] = {}
    for name in _COLUMNS:
        if name not in idx:
            cols[name] = np.zeros(len(rows))
            continue
        j = idx[name]
        vals = np.empty(len(rows))
        for k, r in enumerate(rows):
            try:
                vals[k] = float(r[j])
            except ValueError:
                raise InputError(f"{path}:{lines[k]}: column {name}: bad value {r[j]!r}") from None
            # float() accepts nan/inf: a NaN t_s slips past the order check and stops the replay's
            # binning, a NaN position gives NaN estimates
            if not math.isfinite(vals[k]):
                raise InputError(f"{path}:{lines[k]}: column {name}: value {r[j]!r} is not finite")
        cols[name] = vals
    back = np.flatnonzero(np.diff(cols["t_s"]) < 0)
    if len(back):
        k = int(back[0]) + 1
        raise InputError(f"{path}:{lines[k]}: column t_s goes back in time ({cols['t_s'][k]} after "
                         f"{cols['t_s'][k - 1]})")
    log = FlightLog(name=path.stem, **cols)
    return _with_truth(log, read_sidecar(path), path)


def read_flight(path: str | Path, *, home: tuple[float, float] | None = None,
                tz: str | tzinfo | None = None) -> FlightLog:
    """Read a flight by its extension: ``.csv`` (shared format) or ``.mat`` (MPACT-Lab AFAR).

    For AERPAW logs pass the power log; its ``_quality_log`` and ``_vehicle_log`` siblings are found
    by name.

    Parameters
    ----------
    path : str or Path
        The flight file.
    home : tuple of float, optional
        ``(lat_deg, lon_deg)`` of the field's home, used by :func:`read_flight_mat` to check the
        latitude/longitude order; default: the AFAR 2023 field's.
    tz : str or tzinfo, optional
        AERPAW logs only: the zone of the radio logs' wall clock (see :func:`read_aerpaw_logs`).

    Returns
    -------
    FlightLog
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such flight file")
    if path.suffix.lower() == ".mat":
        return read_flight_mat(path, home=home)
    if path.name.endswith("_power_log.txt"):
        stem = path.name[: -len("_power_log.txt")]
        return read_aerpaw_logs(path, path.with_name(stem + "_quality_log.txt"),
                                path.with_name(stem + "_vehicle_log.txt"), name=stem, tz=tz)
    return read_flight_csv(path)
