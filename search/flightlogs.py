"""Readers for recorded flights: the shared CSV format, MPACT-Lab AFAR ``.mat`` and AERPAW logs.

Every reader returns a :class:`FlightLog`: one row per sounder measurement with the vehicle
state interpolated to it, plus the true rover position when a JSON sidecar gives it. Times
are seconds since the first row, so a deadline of 180 s means "180 s after the log starts".
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np

from search.errors import InputError

__all__ = [
    "FlightLog",
    "read_flight",
    "read_flight_csv",
    "read_flight_mat",
    "read_aerpaw_logs",
    "read_sidecar",
]

_COLUMNS = ("t_s", "lat_deg", "lon_deg", "alt_m", "roll_deg", "pitch_deg", "yaw_deg",
            "power_db", "quality_db")

#: One sounder measurement: a 4095-chip m-sequence at 125 kchip/s (32.76 ms).
_SOUNDER_PERIOD_S = 4095 / 125e3

#: A ``.mat`` track whose median point lies farther than this from the field's home is refused.
_NEAR_HOME_M = 5000.0


@dataclass
class FlightLog:
    """One recorded flight: arrays of equal length, one entry per sounder measurement.

    Attributes
    ----------
    name : str
        File stem, used in reports.
    t_s : ndarray
        Seconds since the first row (non-decreasing).
    lat_deg, lon_deg, alt_m : ndarray
        UAV position (WGS84) and altitude above the take-off point.
    roll_deg, pitch_deg, yaw_deg : ndarray
        UAV attitude (yaw 0 = north, clockwise); zeros when the log has none.
    power_db, quality_db : ndarray
        Sounder power and quality.
    rover_lat_deg, rover_lon_deg : float or None
        The true rover position when a sidecar gives it.
    meta : dict
        The sidecar's other fields.
    """

    name: str
    t_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    roll_deg: np.ndarray
    pitch_deg: np.ndarray
    yaw_deg: np.ndarray
    power_db: np.ndarray
    quality_db: np.ndarray
    rover_lat_deg: float | None = None
    rover_lon_deg: float | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.t_s)
        for name in _COLUMNS:
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (n,):
                raise InputError(f"flight {self.name!r}: column {name} has shape {arr.shape}, expected ({n},)")
            setattr(self, name, arr)
        if n and np.any(np.diff(self.t_s) < 0):
            raise InputError(f"flight {self.name!r}: t_s is not non-decreasing")

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def has_truth(self) -> bool:
        """True when the true rover position is known."""
        return self.rover_lat_deg is not None and self.rover_lon_deg is not None

    def until(self, t_s: float) -> "FlightLog":
        """The rows with ``t_s <= t_s`` only (causal replay)."""
        k = int(np.searchsorted(self.t_s, t_s, side="right"))
        kw = {c: getattr(self, c)[:k] for c in _COLUMNS}
        return FlightLog(name=self.name, rover_lat_deg=self.rover_lat_deg,
                         rover_lon_deg=self.rover_lon_deg, meta=dict(self.meta), **kw)


def read_sidecar(path: str | Path) -> dict:
    """Read the JSON sidecar beside a flight file (``F.json`` for ``F.csv``); ``{}`` if absent."""
    side = Path(path).with_suffix(".json")
    if not side.exists():
        return {}
    try:
        meta = json.loads(side.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{side}: not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise InputError(f"{side}: expected a JSON object")
    return meta


def _with_truth(log: FlightLog, meta: dict) -> FlightLog:
    lat, lon = meta.get("rover_lat_deg"), meta.get("rover_lon_deg")
    if lat is not None and lon is not None:
        log.rover_lat_deg, log.rover_lon_deg = float(lat), float(lon)
    log.meta = {k: v for k, v in meta.items() if k not in ("rover_lat_deg", "rover_lon_deg")}
    return log


def read_flight_csv(path: str | Path) -> FlightLog:
    """Read a flight in the shared CSV format (header row, one row per measurement) and its sidecar.

    Parameters
    ----------
    path : str or Path
        The CSV file; ``F.json`` beside ``F.csv`` is read as the sidecar.

    Returns
    -------
    FlightLog

    Raises
    ------
    search.errors.InputError
        The file cannot be read, lacks a required column, has a row whose field count differs
        from the header's, a value that is not a finite number, or ``t_s`` going back in time;
        the message names ``path:line`` and the column.
    """
    path = Path(path)
    try:
        with path.open(newline="") as fh:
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
    return _with_truth(log, read_sidecar(path))


def _median_distance_m(lat: np.ndarray, lon: np.ndarray, home: tuple[float, float]) -> float:
    """Great-circle distance (m) from *home* to the track's median point; inf if not a position."""
    mlat, mlon = float(np.nanmedian(lat)), float(np.nanmedian(lon))
    if not (math.isfinite(mlat) and math.isfinite(mlon) and abs(mlat) <= 90 and abs(mlon) <= 180):
        return math.inf
    p1, p2 = math.radians(home[0]), math.radians(mlat)
    dl = math.radians(mlon - home[1])
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * 6371008.8 * math.asin(min(1.0, math.sqrt(a)))


def _default_home() -> tuple[float, float]:
    from search.field import Field  # imported here: the field pulls in shapely and channel

    home = Field.load().home
    return home.lat, home.lon


def read_flight_mat(path: str | Path, *, home: tuple[float, float] | None = None) -> FlightLog:
    """Read an MPACT-Lab AFAR ``.mat`` file and its sidecar.

    The variables are ``mX`` (longitude, deg), ``mY`` (latitude, deg), ``mZ`` (altitude, m),
    ``mpower``, ``mquality``, ``mRoll``, ``mPitch``, ``mYaw`` (deg) and ``timestamp_power``
    (seconds, any origin); MPACT-Lab's ``data_gener_afar_sensors.m`` reads
    ``lat_all = matdata.mY; lon_all = matdata.mX``.

    At the AFAR site both orders are valid coordinates (35.7 N, 78.7 W), so the order is checked
    physically: the track's median point must lie within 5 km of the field's *home*. The
    MPACT-Lab order is used when it does; the transposed order (``mX`` latitude, as some
    converters write) only when it alone does.

    Parameters
    ----------
    path : str or Path
        The ``.mat`` file; ``F.json`` beside ``F.mat`` is read as the sidecar.
    home : tuple of float, optional
        ``(lat_deg, lon_deg)`` of the field's home; default: the shipped AFAR 2023 field's.

    Returns
    -------
    FlightLog

    Raises
    ------
    search.errors.InputError
        The file cannot be read, lacks a variable, has variables of different lengths, holds a
        non-finite value (naming the variable and index), has timestamps going back in time, or
        its track lies near *home* in neither order (the message names the file).
    """
    import scipy.io

    path = Path(path)
    try:
        mat = scipy.io.loadmat(str(path), squeeze_me=True)
    except Exception as exc:  # scipy raises several types for broken files
        raise InputError(f"{path}: cannot read .mat ({exc})") from exc
    need = ("mX", "mY", "mZ", "mpower", "mquality")
    missing = [k for k in need if k not in mat]
    if missing:
        raise InputError(f"{path}: missing variables {missing}")

    def col(key: str, n: int | None = None) -> np.ndarray:
        if key not in mat:
            return np.zeros(n or 0)
        return np.atleast_1d(np.asarray(mat[key], dtype=np.float64)).ravel()

    lat, lon = col("mY"), col("mX")
    n = len(lat)
    if "timestamp_power" in mat:
        ts = col("timestamp_power")
        t_s = ts - ts[0]
    else:
        t_s = np.arange(n) * 0.032760
    cols = dict(t_s=t_s, lat_deg=lat, lon_deg=lon, alt_m=col("mZ"), power_db=col("mpower"),
                quality_db=col("mquality"), roll_deg=col("mRoll", n), pitch_deg=col("mPitch", n),
                yaw_deg=col("mYaw", n))
    source = dict(t_s="timestamp_power", lat_deg="mY", lon_deg="mX", alt_m="mZ", power_db="mpower",
                  quality_db="mquality", roll_deg="mRoll", pitch_deg="mPitch", yaw_deg="mYaw")
    for k, v in cols.items():
        if len(v) == 0:
            cols[k] = np.zeros(n)
        elif len(v) != n:
            raise InputError(f"{path}: variable for {k} has {len(v)} entries, expected {n}")
        bad = np.flatnonzero(~np.isfinite(cols[k]))
        if bad.size:  # as the CSV reader: a NaN position or time would freeze a replay
            raise InputError(f"{path}: variable {source[k]}: {bad.size} non-finite value(s), the first at "
                             f"index {int(bad[0])} ({cols[k][bad[0]]!r})")
    back = np.flatnonzero(np.diff(cols["t_s"]) < 0)
    if back.size:
        raise InputError(f"{path}: variable timestamp_power goes back in time at index {int(back[0]) + 1}")
    home = _default_home() if home is None else (float(home[0]), float(home[1]))
    if n and _median_distance_m(lat, lon, home) > _NEAR_HOME_M:
        if _median_distance_m(lon, lat, home) > _NEAR_HOME_M:
            raise InputError(f"{path}: the track (median mY={np.nanmedian(lat):.6f}, mX={np.nanmedian(lon):.6f}) "
                             f"lies more than {_NEAR_HOME_M / 1000:.0f} km from the field's home "
                             f"({home[0]:.6f}, {home[1]:.6f}) with mY/mX as latitude/longitude and with "
                             "them swapped; wrong field or not a position")
        cols["lat_deg"], cols["lon_deg"] = lon, lat  # transposed file: mX holds the latitude
    log = FlightLog(name=path.stem, **cols)
    return _with_truth(log, read_sidecar(path))


_TS_LINE = re.compile(r"^\[(?P<ts>[^\]]+)\]\s*(?P<rest>.*)$")


def _parse_ts(text: str, where: str) -> float:
    try:
        return datetime.fromisoformat(text.strip()).timestamp()
    except ValueError as exc:
        raise InputError(f"{where}: bad timestamp {text!r}") from exc


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read {what} ({exc})") from exc


def _check_sorted(t: np.ndarray, lines: list[int], path: Path) -> None:
    """Raise unless the timestamps *t* (read from *lines* of *path*) are non-decreasing."""
    back = np.flatnonzero(np.diff(t) < 0)
    if len(back):
        k = int(back[0]) + 1
        raise InputError(f"{path}:{lines[k]}: timestamp goes back in time ({t[k]:.6f} after {t[k - 1]:.6f})")


def _read_value_log(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """AERPAW radio log: ``[YYYY-mm-dd HH:MM:SS.ffffff] COUNTER VALUE`` per line, in time order."""
    ts, vals, lines = [], [], []
    for k, line in enumerate(_read_text(path, "AERPAW radio log").splitlines(), 1):
        if not line.strip():
            continue
        m = _TS_LINE.match(line)
        parts = (m.group("rest") if m else line).split()
        if not m or not parts:
            raise InputError(f"{path}:{k}: expected '[timestamp] counter value'")
        try:
            vals.append(float(parts[-1]))
        except ValueError as exc:
            raise InputError(f"{path}:{k}: bad value {parts[-1]!r}") from exc
        if not math.isfinite(vals[-1]):
            raise InputError(f"{path}:{k}: value {parts[-1]!r} is not finite")
        ts.append(_parse_ts(m.group("ts"), f"{path}:{k}"))
        lines.append(k)
    t = np.array(ts)
    _check_sorted(t, lines, path)  # the power/quality match below relies on it
    return t, np.array(vals)


def _read_vehicle_log(path: Path) -> dict[str, np.ndarray]:
    """Vehicle log as CSV with a header naming lat/lon/alt (+ roll/pitch/yaw) and a time column.

    The time column is ``timestamp`` (ISO 8601 or UNIX seconds) or a ``[timestamp]`` line prefix;
    rows must be in time order and values finite.
    """
    numbered = [(k, ln) for k, ln in enumerate(_read_text(path, "AERPAW vehicle log").splitlines(), 1) if ln.strip()]
    lines = [ln for _, ln in numbered]
    if not lines:
        raise InputError(f"{path}: empty vehicle log")

    def split(line: str) -> tuple[str | None, list[str]]:
        m = _TS_LINE.match(line)
        if m:
            return m.group("ts"), [p.strip() for p in m.group("rest").split(",")]
        return None, [p.strip() for p in line.split(",")]

    _, header = split(lines[0])
    names = [h.lower() for h in header]
    alias = {"latitude": "lat", "lat_deg": "lat", "longitude": "lon", "lon_deg": "lon", "lng": "lon",
             "altitude": "alt", "alt_m": "alt", "roll_deg": "roll", "pitch_deg": "pitch",
             "yaw_deg": "yaw", "heading": "yaw", "time": "timestamp", "t": "timestamp"}
    names = [alias.get(n, n) for n in names]
    for need in ("lat", "lon", "alt"):
        if need not in names:
            raise InputError(f"{path}: vehicle log header lacks {need!r} (has {header})")
    out: dict[str, list[float]] = {n: [] for n in ("t", "lat", "lon", "alt", "roll", "pitch", "yaw")}
    rows: list[int] = []
    for k, line in numbered[1:]:
        ts, parts = split(line)
        if len(parts) != len(names):
            raise InputError(f"{path}:{k}: {len(parts)} fields, header has {len(names)}")
        row = dict(zip(names, parts))
        if "timestamp" in row:
            v = row["timestamp"]
            try:
                t = float(v)
            except ValueError:
                t = _parse_ts(v, f"{path}:{k}")
        elif ts is not None:
            t = _parse_ts(ts, f"{path}:{k}")
        else:
            raise InputError(f"{path}:{k}: no timestamp")
        if not math.isfinite(t):
            raise InputError(f"{path}:{k}: timestamp {t!r} is not finite")
        out["t"].append(t)
        rows.append(k)
        for n in ("lat", "lon", "alt", "roll", "pitch", "yaw"):
            try:
                out[n].append(float(row.get(n, 0.0)))
            except ValueError as exc:
                raise InputError(f"{path}:{k}: bad {n} value {row.get(n)!r}") from exc
            if not math.isfinite(out[n][-1]):
                raise InputError(f"{path}:{k}: {n} value {row.get(n)!r} is not finite")
    res = {k: np.array(v) for k, v in out.items()}
    _check_sorted(res["t"], rows, path)
    return res


def read_aerpaw_logs(power_log: str | Path, quality_log: str | Path, vehicle_log: str | Path,
                     name: str | None = None) -> FlightLog:
    """Join AERPAW's power, quality and vehicle logs into one :class:`FlightLog`.

    Power rows drive the timeline; quality is matched by nearest time and the vehicle state is
    linearly interpolated (yaw on the circle). A sidecar beside the power log gives the truth.

    Parameters
    ----------
    power_log, quality_log, vehicle_log : str or Path
        The three logs (see :func:`read_flight` for the names AERPAW gives them).
    name : str, optional
        Flight name; default: the power log's stem without ``_power_log``.

    Returns
    -------
    FlightLog

    Raises
    ------
    search.errors.InputError
        A log is unreadable, empty, not in time order or has a non-finite value; a power row lies
        outside the vehicle log's time span by more than one vehicle-log interval (a UTC vs local
        time mix-up, say); or the nearest quality row to a power row is more than one sounder
        period (32.76 ms) away. The message names the files.
    """
    power_log, quality_log, vehicle_log = Path(power_log), Path(quality_log), Path(vehicle_log)
    tp, p = _read_value_log(power_log)
    tq, q = _read_value_log(quality_log)
    veh = _read_vehicle_log(vehicle_log)
    if len(tp) == 0 or len(tq) == 0 or len(veh["t"]) == 0:
        raise InputError("AERPAW logs: a log has no rows")
    tv = veh["t"]
    # np.interp clamps outside the vehicle log: logs that do not overlap would give one fixed
    # position without error, so allow only one vehicle-log interval past either end
    tol_v = float(np.median(np.diff(tv))) if len(tv) > 1 else 1.0
    outside = (tp < tv[0] - tol_v) | (tp > tv[-1] + tol_v)
    if np.any(outside):
        raise InputError(
            f"AERPAW logs: {int(outside.sum())} of {len(tp)} rows of {power_log} "
            f"(spanning {tp[0]:.3f}..{tp[-1]:.3f} s) lie outside the time span of {vehicle_log} "
            f"({tv[0]:.3f}..{tv[-1]:.3f} s, tolerance {tol_v:.3f} s); the power log starts "
            f"{tp[0] - tv[0]:+.1f} s from the vehicle log (different time zones?)")
    iq = np.clip(np.searchsorted(tq, tp), 0, len(tq) - 1)
    iq_prev = np.clip(iq - 1, 0, len(tq) - 1)
    iq = np.where(np.abs(tq[iq_prev] - tp) < np.abs(tq[iq] - tp), iq_prev, iq)
    gap = np.abs(tq[iq] - tp)
    far = gap > _SOUNDER_PERIOD_S * (1 + 1e-6)  # the relative slack absorbs float rounding of the stamps
    if np.any(far):
        k = int(np.argmax(far))
        raise InputError(
            f"AERPAW logs: {int(far.sum())} of {len(tp)} rows of {power_log} have no row of "
            f"{quality_log} within one sounder period ({_SOUNDER_PERIOD_S * 1e3:.2f} ms); the first, "
            f"power row {k + 1}, is {gap[k]:.3f} s from the nearest")

    def interp(key: str) -> np.ndarray:
        return np.interp(tp, tv, veh[key])

    yaw = np.degrees(np.arctan2(np.interp(tp, tv, np.sin(np.radians(veh["yaw"]))),
                                np.interp(tp, tv, np.cos(np.radians(veh["yaw"]))))) % 360.0
    log = FlightLog(name=name or power_log.stem.replace("_power_log", ""), t_s=tp - tp[0],
                    lat_deg=interp("lat"), lon_deg=interp("lon"), alt_m=interp("alt"),
                    roll_deg=interp("roll"), pitch_deg=interp("pitch"), yaw_deg=yaw,
                    power_db=p, quality_db=q[iq])
    return _with_truth(log, read_sidecar(power_log))


def read_flight(path: str | Path, *, home: tuple[float, float] | None = None) -> FlightLog:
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
                                path.with_name(stem + "_vehicle_log.txt"), name=stem)
    return read_flight_csv(path)
