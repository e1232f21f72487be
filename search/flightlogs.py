"""Readers for recorded flights: the shared CSV format, MPACT-Lab AFAR ``.mat`` and AERPAW logs.

Every reader returns a :class:`FlightLog`: one row per sounder measurement with the vehicle
state interpolated to it, plus the true rover position when a JSON sidecar gives it. Times
are seconds since the first row, so a deadline of 180 s means "180 s after the log starts".
"""

from __future__ import annotations

import csv
import json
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
    """Read a flight in the shared CSV format (header row, one row per measurement) and its sidecar."""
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
            except IndexError:
                raise InputError(f"{path}:{lines[k]}: row has {len(r)} fields, column {name} is field "
                                 f"{j + 1}") from None
            except ValueError:
                raise InputError(f"{path}:{lines[k]}: column {name}: bad value {r[j]!r}") from None
        cols[name] = vals
    back = np.flatnonzero(np.diff(cols["t_s"]) < 0)
    if len(back):
        k = int(back[0]) + 1
        raise InputError(f"{path}:{lines[k]}: column t_s goes back in time ({cols['t_s'][k]} after "
                         f"{cols['t_s'][k - 1]})")
    log = FlightLog(name=path.stem, **cols)
    return _with_truth(log, read_sidecar(path))


def read_flight_mat(path: str | Path) -> FlightLog:
    """Read an MPACT-Lab AFAR ``.mat`` file (mX/mY = lat/lon... see notes) and its sidecar.

    The variables are ``mX`` (latitude, deg), ``mY`` (longitude, deg), ``mZ`` (altitude, m),
    ``mpower``, ``mquality``, ``mRoll``, ``mPitch``, ``mYaw`` (deg) and ``timestamp_power``
    (seconds, any origin). If ``mX`` looks like a longitude (negative at the AFAR site, larger
    in magnitude than 90) the two are swapped.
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

    lat, lon = col("mX"), col("mY")
    if np.nanmedian(np.abs(lat)) > 90:
        lat, lon = lon, lat
    n = len(lat)
    if "timestamp_power" in mat:
        ts = col("timestamp_power")
        t_s = ts - ts[0]
    else:
        t_s = np.arange(n) * 0.032760
    cols = dict(t_s=t_s, lat_deg=lat, lon_deg=lon, alt_m=col("mZ"), power_db=col("mpower"),
                quality_db=col("mquality"), roll_deg=col("mRoll", n), pitch_deg=col("mPitch", n),
                yaw_deg=col("mYaw", n))
    for k, v in cols.items():
        if len(v) == 0:
            cols[k] = np.zeros(n)
        elif len(v) != n:
            raise InputError(f"{path}: variable for {k} has {len(v)} entries, expected {n}")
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


def _read_value_log(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """AERPAW radio log: ``[YYYY-mm-dd HH:MM:SS.ffffff] COUNTER VALUE`` per line."""
    ts, vals = [], []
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
        ts.append(_parse_ts(m.group("ts"), f"{path}:{k}"))
    return np.array(ts), np.array(vals)


def _read_vehicle_log(path: Path) -> dict[str, np.ndarray]:
    """Vehicle log as CSV with a header naming lat/lon/alt (+ roll/pitch/yaw) and a time column.

    The time column is ``timestamp`` (ISO 8601 or UNIX seconds) or a ``[timestamp]`` line prefix.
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
        out["t"].append(t)
        for n in ("lat", "lon", "alt", "roll", "pitch", "yaw"):
            try:
                out[n].append(float(row.get(n, 0.0)))
            except ValueError as exc:
                raise InputError(f"{path}:{k}: bad {n} value {row.get(n)!r}") from exc
    return {k: np.array(v) for k, v in out.items()}


def read_aerpaw_logs(power_log: str | Path, quality_log: str | Path, vehicle_log: str | Path,
                     name: str | None = None) -> FlightLog:
    """Join AERPAW's power, quality and vehicle logs into one :class:`FlightLog`.

    Power rows drive the timeline; quality is matched by nearest time and the vehicle state is
    linearly interpolated (yaw on the circle). A sidecar beside the power log gives the truth.
    """
    power_log, quality_log, vehicle_log = Path(power_log), Path(quality_log), Path(vehicle_log)
    tp, p = _read_value_log(power_log)
    tq, q = _read_value_log(quality_log)
    veh = _read_vehicle_log(vehicle_log)
    if len(tp) == 0 or len(tq) == 0 or len(veh["t"]) == 0:
        raise InputError("AERPAW logs: a log has no rows")
    order = np.argsort(veh["t"], kind="stable")
    tv = veh["t"][order]
    iq = np.clip(np.searchsorted(tq, tp), 0, len(tq) - 1)
    iq_prev = np.clip(iq - 1, 0, len(tq) - 1)
    iq = np.where(np.abs(tq[iq_prev] - tp) < np.abs(tq[iq] - tp), iq_prev, iq)

    def interp(key: str) -> np.ndarray:
        return np.interp(tp, tv, veh[key][order])

    yaw = np.degrees(np.arctan2(np.interp(tp, tv, np.sin(np.radians(veh["yaw"][order]))),
                                np.interp(tp, tv, np.cos(np.radians(veh["yaw"][order]))))) % 360.0
    log = FlightLog(name=name or power_log.stem.replace("_power_log", ""), t_s=tp - tp[0],
                    lat_deg=interp("lat"), lon_deg=interp("lon"), alt_m=interp("alt"),
                    roll_deg=interp("roll"), pitch_deg=interp("pitch"), yaw_deg=yaw,
                    power_db=p, quality_db=q[iq])
    return _with_truth(log, read_sidecar(power_log))


def read_flight(path: str | Path) -> FlightLog:
    """Read a flight by its extension: ``.csv`` (shared format) or ``.mat`` (MPACT-Lab AFAR).

    For AERPAW logs pass the power log; its ``_quality_log`` and ``_vehicle_log`` siblings are found
    by name.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such flight file")
    if path.suffix.lower() == ".mat":
        return read_flight_mat(path)
    if path.name.endswith("_power_log.txt"):
        stem = path.name[: -len("_power_log.txt")]
        return read_aerpaw_logs(path, path.with_name(stem + "_quality_log.txt"),
                                path.with_name(stem + "_vehicle_log.txt"), name=stem)
    return read_flight_csv(path)
